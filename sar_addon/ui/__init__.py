"""The interface: operators, panels, menus and preferences, over `blender` and `core`."""
