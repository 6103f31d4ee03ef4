"""A hold keyed as two identical poses stays held through the batch command and the operator,
with Foot Lock on and off, while the gaps beside it keep their motion (issue 25, item 1)."""
import zipfile
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon_clip import operator_filled  # noqa: E402
from sar_addon import batch  # noqa: E402
from sar_addon.core.bvh import format_bvh, read_bvh  # noqa: E402
from sar_addon.core.skeleton import Skeleton, forward_kinematics  # noqa: E402

MODEL = Path(__file__).resolve().parents[1] / "sar_addon" / "sar_model.pt"
CLIPS = ("data/dataset-1_byebye_old_001.bvh", "data/dataset-1_walk_normal_001.bvh")
KEYS = [1, 31, 61, 91]  # frames 31 and 61 hold one pose


@pytest.fixture(scope="module", params=CLIPS, ids=["wave", "walk"])
def held(request, bandai_dir, tmp_path_factory):
    """A held-out clip whose frame 61 is frame 31's pose again: the hold an animator keys."""
    d = tmp_path_factory.mktemp("hold")
    with zipfile.ZipFile(bandai_dir / "dataset-1" / "data.zip") as z:
        (d / "clip.bvh").write_bytes(z.read(request.param))
    bvh = read_bvh(d / "clip.bvh")
    bvh.rotations[60], bvh.positions[60] = bvh.rotations[30], bvh.positions[30]
    (d / "held.bvh").write_text(format_bvh(bvh))
    return d / "held.bvh"


def joints(bvh):
    return forward_kinematics(bvh.rotations, bvh.positions[:, 1], Skeleton.from_bvh(bvh))[1]


def drift_cm(positions):
    """The furthest any joint strays from the held pose between the hold's keys (file units)."""
    return np.linalg.norm(positions[31:60] - positions[30], axis=-1).max()


@pytest.mark.parametrize("lock", ["--foot-lock", "--no-foot-lock"])
def test_the_batch_command_holds_two_identical_keys(held, lock, tmp_path):
    out = tmp_path / "out.bvh"
    assert batch.main([str(held), "--keys", ",".join(map(str, KEYS)), "--model", str(MODEL),
                       lock, "--output", str(out)]) == 0
    p = joints(read_bvh(out))
    assert drift_cm(p) < 0.2  # every joint within 2 mm of the key pose
    assert np.linalg.norm(p[1:30] - p[0], axis=-1).max() > 2.0  # the gaps beside it move


def test_the_operator_holds_two_identical_keys(held):
    with operator_filled(held, KEYS, model_path=str(MODEL)) as arm:
        scene, heads = bpy.context.scene, []
        for f in range(31, 62):
            scene.frame_set(f)
            heads.append([arm.matrix_world @ b.head for b in arm.pose.bones])
    heads = np.array(heads)  # metres in Blender's axes, the imported armature's
    assert np.linalg.norm(heads - heads[0], axis=-1).max() < 0.002
