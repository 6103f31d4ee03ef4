"""Knowledge per joint: known (B, N, J + 1) through the base, the fill and training; whole-pose
knowledge gives exactly what it gave before the per-joint terms existed."""
import numpy as np
import pytest
import torch

from model.net.export import script
from model.net.inbetween import PER_JOINT_WEIGHTS, config_of, load_weights
from model.train import tasks
from model.net.build import make_model
from model.train.config import TrainConfig
from model.train.objective import Objective
from sar_addon.core.models import DEFAULT_MODEL, load_torchscript
from test_network import motion, random_model

J = 7  # the test skeleton of test_network


def per_joint_known(batch, n):
    known = torch.zeros(batch, n, J + 1, dtype=torch.bool)
    known[:, [0, n - 1]] = True
    known[:, 9, 3:5] = True        # the left leg pinned inside the gap
    known[:, 14:17, 5:7] = True    # the right leg on three frames
    known[:, :, 2] = True          # the spine on every frame
    return known


def trained_like(model):
    """Per-joint terms as training leaves them: not zero."""
    torch.nn.init.normal_(model.net.cond.weight, std=0.05)
    torch.nn.init.normal_(model.net.encoder.joint_known, std=0.3)
    return model


@pytest.mark.parametrize("graph", ["pipeline", "pairs", "binary", "ar", "parallel"])
def test_known_joints_come_back_bit_for_bit_and_the_scripted_fill_matches(graph):
    model = trained_like(random_model())
    aa, root = motion(2, 24)
    known = per_joint_known(2, 24)
    out, r = model.fill(aa, root, known, graph)
    joints = known[..., :-1]
    assert torch.equal(out[joints], aa[joints])
    assert torch.equal(r[known[..., -1]], root[known[..., -1]])
    assert not torch.equal(out[~joints], aa[~joints])  # the rest is generated
    s_out, s_r = script(model).fill(aa, root, known, graph)
    assert (s_out - out).abs().max() < 1e-5 and (s_r - r).abs().max() < 1e-5


def test_whole_pose_knowledge_as_one_flag_a_frame_or_one_a_joint_is_the_same_fill():
    model = trained_like(random_model())
    aa, root = motion(2, 20)
    known = torch.zeros(2, 20, dtype=torch.bool)
    known[:, [0, 7, 19]] = True
    a = model.fill(aa, root, known)
    b = model.fill(aa, root, known[..., None].expand(2, 20, J + 1))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


def test_what_is_known_of_a_frame_changes_its_fill_only_through_the_per_joint_terms():
    model = trained_like(random_model())
    aa, root = motion(1, 24)
    known = per_joint_known(1, 24)
    with_pins = model.fill(aa, root, known)[0]
    torch.nn.init.zeros_(model.net.cond.weight)
    torch.nn.init.zeros_(model.net.encoder.joint_known)
    without_terms = model.fill(aa, root, known)[0]
    assert (with_pins - without_terms).abs().max() > 1e-3  # the conditioning is used


def test_the_base_runs_through_the_whole_keys_and_the_fill_through_every_known_joint():
    """The base ignores partly known frames (a base bent through them made the residual
    overshoot); the fill still returns each known joint on its frame."""
    model = random_model()
    aa, root = motion(1, 24)
    from model.net.rotations import aa_to_quat
    q = aa_to_quat(aa)
    whole = torch.zeros(1, 24, dtype=torch.bool)
    whole[:, [0, 23]] = True
    known = per_joint_known(1, 24)
    bq, br = model.base(q, root, known)
    wq, wr = model.base(q, root, whole)
    assert torch.equal(bq, wq) and torch.equal(br, wr)
    out = model.fill(aa, root, known)[0]
    assert torch.equal(out[0, 9, 3], aa[0, 9, 3]) and torch.equal(out[0, :, 2], aa[0, :, 2])


def test_the_first_and_last_frames_must_be_wholly_known():
    model = random_model()
    aa, root = motion(1, 12)
    known = torch.ones(1, 12, J + 1, dtype=torch.bool)
    known[0, -1, 4] = False
    with pytest.raises(ValueError, match="first and last frames of every window must be wholly known"):
        model.fill(aa, root, known)
    with pytest.raises(ValueError, match=r"known \(B, N\) or \(B, N, J \+ 1\)"):
        model.fill(aa, root, torch.ones(1, 12, J, dtype=torch.bool))


def test_the_shipped_weights_fill_as_their_file_does_in_the_per_joint_model():
    if not DEFAULT_MODEL.exists():
        pytest.skip("no shipped model")
    from model.tools.canonical import skeleton
    shipped = load_torchscript(DEFAULT_MODEL)
    model = make_model(config_of(shipped), skeleton()).eval()
    load_weights(model, shipped.state_dict())
    g = torch.Generator().manual_seed(3)
    aa = torch.randn(1, 31, 22, 3, generator=g) * 0.3
    root = torch.randn(1, 31, 3, generator=g) * 0.1 + torch.tensor([0.0, 0.9, 0.0])
    known = torch.zeros(1, 31, dtype=torch.bool)
    known[:, [0, 12, 30]] = True
    torch.set_num_threads(1)
    a, b = shipped.fill(aa, root, known), model.fill(aa, root, known)
    assert (a[0] - b[0]).abs().max() < 1e-5 and (a[1] - b[1]).abs().max() < 1e-5
    with pytest.raises(KeyError, match="do not fit"):
        load_weights(model, {k: v for k, v in shipped.state_dict().items()
                             if k != "net.ln_f.weight"})
    assert all(k in model.state_dict() for k in PER_JOINT_WEIGHTS)


def test_training_draws_parts_known_apart_from_the_keys():
    rng = np.random.default_rng(0)
    known = np.zeros(40, bool)
    known[[0, 20, 39]] = True
    parts = [[0, 1, 7], [2], [3, 4], [5, 6]]  # the root part carries the root's position (7)
    out = tasks.sample_parts(rng, known, 400, parts, 0.5)
    assert out.shape == (400, 40, 8)
    assert out[:, known].all()  # the keys stay whole
    extra = out & ~known[None, :, None]
    touched = extra.any((1, 2))
    assert 0.4 < touched.mean() < 0.6
    for i in np.flatnonzero(touched):  # one part, on some frames, every joint of it
        joints = np.flatnonzero(extra[i].any(0))
        assert any(sorted(p) == joints.tolist() for p in parts)
        frames = extra[i][:, joints[0]].sum()
        assert frames == 1 or 2 <= frames <= 6 or frames == 37
    counts = {int(extra[i][:, np.flatnonzero(extra[i].any(0))[0]].sum()) for i in np.flatnonzero(touched)}
    assert 1 in counts and 37 in counts and counts & {2, 3, 4, 5, 6}


def test_the_loss_ignores_known_joints_of_generated_frames():
    from model.net.network import SARConfig
    from model.tools.canonical import skeleton
    cfg = SARConfig(joint_dim=4, spatial_layers=1, spatial_heads=1, width=16, layers=1, heads=2)
    tr = Objective(make_model(cfg, skeleton()), TrainConfig())
    rng = np.random.default_rng(0)
    gt6d = torch.from_numpy(rng.normal(size=(1, 10, 22, 6)).astype(np.float32))
    gt_root = torch.zeros(1, 10, 3)
    known = torch.zeros(1, 10, 23, dtype=torch.bool)
    known[:, [0, 9]] = True
    known[:, 4, 14:18] = True
    off = gt6d.clone()
    off[:, 4, 14:18] += 0.5  # wrong only where known
    assert tr.loss(off, gt_root, gt6d, gt_root, known).item() == 0.0
    off[:, 4, 3] += 0.5      # and where not
    assert tr.loss(off, gt_root, gt6d, gt_root, known).item() > 0.0


def test_a_model_file_from_before_per_joint_keys_says_so_in_one_line():
    from sar_addon.core import errors, models, sequence
    old = models.SlerpModel()
    old.per_joint, old.path, old.version = False, "old.pt", "0.1.0+sar-v15.800"
    aa = np.zeros((3, 22, 3), np.float32)
    partial = (np.array([5]), np.zeros((1, 22, 3), np.float32), np.zeros((1, 3), np.float32),
               np.eye(23, dtype=bool)[[14]])
    with pytest.raises(errors.FillError, match=r"takes whole-pose keys only.*re-export it"):
        sequence.fill_chains(old, [(aa, np.zeros((3, 3), np.float32), np.array([0, 10, 20]), partial)])


def test_trained_per_joint_terms_leave_whole_pose_windows_as_they_were():
    """The terms see partly known frames only: a whole-pose fill is the same, bit for bit, with
    them trained or zero, which is what lets `--tune per_joint` keep every whole-pose result."""
    model = random_model()
    aa, root = motion(2, 24)
    known = torch.zeros(2, 24, dtype=torch.bool)
    known[:, [0, 11, 23]] = True
    for graph in ("pipeline", "parallel"):
        before = model.fill(aa, root, known, graph)
        after = trained_like(model).fill(aa, root, known, graph)
        assert torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])
        torch.nn.init.zeros_(model.net.cond.weight)
        torch.nn.init.zeros_(model.net.encoder.joint_known)


def test_a_lone_partly_known_frame_is_generated_first_a_kept_part_in_order():
    model = random_model()
    known = per_joint_known(1, 24)
    order = model.graphs(known, "pipeline", 8)[0][0].tolist()
    assert order[:3] == [0, 23, 9]  # the keys, then the pin at 9 as the level-1 keyframe
    # the right leg on 14..16 and the spine on every frame are runs: generated in order
    whole = model.graphs(known.all(-1), "pipeline", 8)[0][0].tolist()
    assert order != whole and sorted(order) == sorted(whole)
    runs = known.clone()
    runs[:, 9] = False
    assert model.graphs(runs, "pipeline", 8)[0][0].tolist() == whole
