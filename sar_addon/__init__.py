"""SAR Inbetween: fill the frames between key poses with a learned model.

The motion code in `sar_addon.motion` is plain numpy so that `model/` can share it without bpy.
"""
