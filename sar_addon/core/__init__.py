"""The motion core: plain numpy (and torch only where a model file is loaded), no Blender.

`model/` imports it from here, so the add-on and the training share one copy of the rotations,
BVH reader, skeleton, bone mapping, retargeting, Foot Lock, Key Reduction's fitting and the
windowing of a fill.
"""
