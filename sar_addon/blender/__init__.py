"""The Blender side: reading and writing rigs and their F-curves, the fill of an action, BVH in
and out. Needs bpy; needs nothing from `ui`."""
