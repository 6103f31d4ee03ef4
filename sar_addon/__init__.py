"""SAR Inbetween: fill the frames between key poses with a learned model.

The motion code in `sar_addon.motion` is plain numpy so that `model/` can share it without bpy.
"""


def register():
    from . import operators, preferences, ui  # bpy only once Blender loads the add-on
    preferences.register()
    operators.register()
    ui.register()


def unregister():
    from . import operators, preferences, ui
    ui.unregister()
    operators.unregister()
    preferences.unregister()
