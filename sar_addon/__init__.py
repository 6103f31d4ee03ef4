"""SAR Inbetween: fill the frames between key poses with a learned model.

The motion code in `sar_addon.motion` is plain numpy so that `model/` can share it without bpy.
"""


def register():
    from . import menus, operators, preferences, ui  # bpy only once Blender loads the add-on
    preferences.register()
    operators.register()
    ui.register()
    menus.register()


def unregister():
    from . import menus, operators, preferences, ui
    menus.unregister()
    ui.unregister()
    operators.unregister()
    preferences.unregister()
