"""A small synthetic clip on the Bandai-Namco skeleton, and helpers for the add-on tests."""
import contextlib
import io

import numpy as np

from model.tools.canonical import OFFSETS, canonical_bvh
from sar_addon.core import rotations as rot
from sar_addon.core.bvh import write_bvh


def synthetic_bvh(path, n_frames=61, seed=0):
    """Smooth random rotations of up to ~70 degrees per joint and a walking hip."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None, None] / 30.0
    amp, freq, phase = rng.uniform(0.2, 0.6, (3, 22, 3))
    aa = amp * np.sin(2 * np.pi * 0.4 * (1 + freq) * t + 6 * phase)  # (F, J, 3)
    aa[:, 0] = 0.0
    hips = OFFSETS[1] + np.stack([40 * t[:, 0, 0], 3 * np.sin(5 * t[:, 0, 0]), 10 * t[:, 0, 0]], -1)
    bvh = canonical_bvh(rot.aa_to_quat(aa), hips)
    write_bvh(path, bvh)
    return bvh


def import_bvh(path, frame_start=1):
    import addon_utils
    import bpy
    addon_utils.enable("io_anim_bvh", default_set=True)
    with contextlib.redirect_stdout(io.StringIO()):
        bpy.ops.import_anim.bvh(filepath=str(path), rotate_mode="NATIVE", frame_start=frame_start,
                                use_fps_scale=False, update_scene_fps=True)
    return bpy.context.object


@contextlib.contextmanager
def operator_filled(path, keys, **props):
    """The clip at `path` imported, thinned to `keys` and filled by the operator (keys as keyed,
    `props` its other options), the add-on registered while the armature is in use."""
    import bpy
    import sar_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sar_addon.register()
    try:
        arm = import_bvh(path)
        thin(arm, keys)
        bpy.context.view_layer.objects.active = arm
        assert bpy.ops.anim.sar_fill(keyframes="KEYED", range="KEYS", **props) == {"FINISHED"}
        yield arm
    finally:
        sar_addon.unregister()


def model_file(path, bvh, base="slerp"):
    """An untrained TorchScript model: it returns its base exactly (SLERP between the keys, or
    the spline through them, which reads the keys beyond each gap)."""
    import torch
    from model.net.export import script
    from model.net.network import SARConfig
    from model.net.build import make_model
    from sar_addon.core.skeleton import Skeleton
    torch.manual_seed(0)
    cfg = SARConfig(joint_dim=4, spatial_layers=1, spatial_heads=1, width=16, layers=1, heads=2,
                    base=base)
    script(make_model(cfg, Skeleton.from_bvh(bvh)).eval()).save(str(path))
    return path


def curves_co(obj):
    """{(data_path, index): (K, 2) float32 keys} of obj's action."""
    from sar_addon.blender.fcurves import channelbag
    out = {}
    for fc in channelbag(obj).fcurves:
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[fc.data_path, fc.array_index] = co.reshape(-1, 2)
    return out


def thin(obj, keep):
    """Keep only the keys at frames `keep`."""
    from sar_addon.blender.fcurves import channelbag
    for fc in channelbag(obj).fcurves:
        kp = fc.keyframe_points
        for i in reversed(range(len(kp))):
            if round(kp[i].co[0]) not in keep:
                kp.remove(kp[i], fast=True)
        fc.update()


def slerp_reference(quats, root, keys):
    """numpy SLERP/lerp of (F, J, 4), (F, 3) between the rows `keys` (0-based)."""
    q, r = quats.copy(), root.copy()
    for k0, k1 in zip(keys[:-1], keys[1:]):
        u = (np.arange(k0, k1 + 1) - k0) / (k1 - k0)
        q[k0:k1 + 1] = rot.quat_slerp(quats[k0], quats[k1], u[:, None])
        r[k0:k1 + 1] = root[k0] + (root[k1] - root[k0]) * u[:, None]
    return q, r
