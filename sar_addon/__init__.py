"""SAR Inbetween: fill the frames between key poses with a learned model.

Three layers, each importing only those below it: `core` (numpy, no Blender; `model/` shares it),
`blender` (rigs, F-curves, the fill, BVH in and out) and `ui` (operators, panels, menus,
preferences); `batch` is the command line on top of `blender`.
"""


def register():
    from .blender import background  # bpy only once Blender loads it
    from .ui import live, menus, operators, panels, preferences, variation
    background.register()
    preferences.register()
    operators.register()
    variation.register()
    panels.register()
    menus.register()
    live.register()


def unregister():
    from .blender import background
    from .ui import live, menus, operators, panels, preferences, variation
    live.unregister()
    menus.unregister()
    panels.unregister()
    variation.unregister()
    operators.unregister()
    preferences.unregister()
    background.unregister()
