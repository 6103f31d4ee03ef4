"""Training end to end on a tiny synthetic dataset: checkpoints, logs, and an exact resume."""
import json

import numpy as np
import pytest
import torch

from model.train import data
from model.net import export
from model.net.network import SARConfig
from model.train import tasks
from model.train import trainer as T
from model.tools.canonical import canonical_bvh
from sar_addon.core.bvh import format_bvh
from sar_addon.core.rotations import aa_to_quat

TINY = ["--net-joint-dim", "4", "--net-spatial-layers", "1", "--net-spatial-heads", "1",
        "--net-width", "16", "--net-layers", "1", "--net-heads", "2", "--batch", "4",
        "--warmup", "2", "--val-every", "2", "--threads", "1", "--max-gap", "20"]


@pytest.fixture
def clips(tmp_path, monkeypatch):
    """Twelve smooth 100-frame clips on the canonical skeleton, and an isolated cache and runs."""
    monkeypatch.setattr(data, "CACHE_DIR", tmp_path / "cache")
    monkeypatch.setattr(T, "RUNS", tmp_path / "runs")
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 100)[:, None, None]
    folder = tmp_path / "bvh"
    folder.mkdir()
    for i in range(12):
        a, b = rng.normal(scale=0.4, size=(2, 1, 22, 3))
        q = aa_to_quat(a + (b - a) * t + 0.1 * np.sin(7 * t + a))
        q[:, 0] = [1, 0, 0, 0]
        hips = np.array([0.0, 93.0, 0.0]) + 100 * t[:, 0] * rng.normal(size=3) * [1, 0, 1]
        (folder / f"clip_{i:02d}.bvh").write_text(format_bvh(canonical_bvh(q, hips)))
    return folder


def run(folder, *extra):
    T.main(["--data", str(folder), "--name", "tiny", *TINY, *extra])
    log = [json.loads(line) for line in (T.RUNS / "tiny" / "log.jsonl").read_text().splitlines()]
    return torch.load(T.RUNS / "tiny" / "ckpt.pt", weights_only=False), log


def test_resumed_training_equals_an_uninterrupted_run(clips):
    whole, whole_log = run(clips, "--steps", "6", "--tf-fraction", "0.5")
    assert whole["step"] == 6 and whole["config"]["net"]["width"] == 16
    assert [r["step"] for r in whole_log] == list(range(6))
    assert "smooth" in whole_log[-2] and "val_mpjpe" in whole_log[-1]  # step two ran, and validation
    (T.RUNS / "tiny").rename(T.RUNS / "whole")

    real_lr = T.lr_at

    def interrupted(step, tc):
        if step == 4:  # killed just after the step-4 checkpoint
            raise KeyboardInterrupt
        return real_lr(step, tc)

    T.lr_at = interrupted
    try:
        with pytest.raises(KeyboardInterrupt):
            run(clips, "--steps", "6", "--tf-fraction", "0.5")
    finally:
        T.lr_at = real_lr
    resumed, log = run(clips)
    assert resumed["step"] == 6 and [r["step"] for r in log] == list(range(6))
    for k, v in whole["model"].items():
        assert torch.equal(v, resumed["model"][k]), k


def test_a_resume_can_change_the_budget(clips, capsys):
    run(clips, "--steps", "2")
    state, log = run(clips, "--steps", "4", "--smooth-every", "1")
    assert state["step"] == 4 and state["config"]["train"]["smooth_every"] == 1
    assert "resuming with steps 2 -> 4, smooth_every 2 -> 1" in capsys.readouterr().out


def test_a_fine_tune_starts_from_an_exported_model_file_as_from_its_run(clips, tmp_path):
    base, _ = run(clips, "--steps", "2")
    (T.RUNS / "tiny").rename(T.RUNS / "base")
    model = T.make_model(SARConfig(**base["config"]["net"]), data.load_motion(clips).skeleton)
    model.load_state_dict(base["model"])
    model.version = "0.1.0+base.2"
    export.script(model.eval()).save(str(tmp_path / "base.pt"))
    from_run, _ = run(clips, "--steps", "3", "--init", "base", "--net-width", "8")
    (T.RUNS / "tiny").rename(T.RUNS / "from-run")
    from_file, _ = run(clips, "--steps", "3", "--init", str(tmp_path / "base.pt"))
    assert from_file["config"]["net"] == from_run["config"]["net"] == base["config"]["net"]
    assert from_file["config"]["init"] == {"run": str(tmp_path / "base.pt"), "step": 2, "elapsed": None}
    for k, v in from_run["model"].items():
        assert torch.equal(v, from_file["model"][k]), k
    (T.RUNS / "tiny").rename(T.RUNS / "from-file")
    # a fine-tune onto another base takes --net-base as given, the shapes from the file
    rebased, _ = run(clips, "--steps", "3", "--init", str(tmp_path / "base.pt"), "--net-base",
                     "spline", "--net-width", "8")
    assert rebased["config"]["net"] == {**base["config"]["net"], "base": "spline"}
    with pytest.raises(SystemExit, match="no such model file"):
        run(clips, "--name", "other", "--init", str(tmp_path / "missing.pt"))
    with pytest.raises(SystemExit, match="give a run under"):
        run(clips, "--name", "other2", "--init", "no-such-run")


def test_a_fine_tune_can_keep_some_temporal_blocks_of_a_deeper_network(clips):
    """--init-blocks: the kept blocks' weights, renumbered in the order given, every other
    weight as it was, the config's layers to match; a block that is not there is refused."""
    deep, _ = run(clips, "--steps", "2", "--net-layers", "3")
    (T.RUNS / "tiny").rename(T.RUNS / "deep")
    init = T.read_init("deep")
    cut = T.keep_blocks(init, [2, 0])
    assert cut["config"]["net"] == {**init["config"]["net"], "layers": 2}
    for k, v in init["model"].items():
        if k.startswith("net.blocks.1."):
            continue
        new = k.replace("net.blocks.2.", "net.blocks.X.").replace("net.blocks.0.", "net.blocks.1.")
        assert torch.equal(cut["model"][new.replace("net.blocks.X.", "net.blocks.0.")], v), k
    assert len(cut["model"]) == len(init["model"]) - sum(k.startswith("net.blocks.1.")
                                                         for k in init["model"])
    shallow, _ = run(clips, "--steps", "2", "--init", "deep", "--init-blocks", "2,0")
    assert shallow["config"]["net"]["layers"] == 2
    for bad in ([3], [0, 0], []):
        with pytest.raises(SystemExit, match="--init-blocks"):
            T.keep_blocks(init, bad)


def test_one_list_of_graph_kinds():
    """sar_addon.sequence.GRAPHS is the list: the trainer draws each of its graphs, build_graph
    knows it and names it, and the model accepts it, "parallel" and "smoothing"."""
    from model.net import graph as G
    from model.net.network import SARConfig
    from model.tools.canonical import skeleton
    from sar_addon.core.models import GRAPHS
    assert set(T.GRAPH_SHARES) | {"pipeline_nosmooth", "pairs"} == set(GRAPHS)  # pairs: --pairs-share
    assert abs(sum(T.GRAPH_SHARES.values()) - 1) < 1e-12 and G.KINDS is GRAPHS
    with pytest.raises(ValueError, match="; use one of " + ", ".join(GRAPHS) + "$"):
        G.build_graph([True, False, True], "spline")
    model = T.make_model(SARConfig(joint_dim=4, spatial_layers=1, spatial_heads=1, width=16,
                                   layers=1, heads=2), skeleton())
    assert model.graph_kinds == [*GRAPHS, "parallel", "smoothing"]
    known = torch.tensor([[True, False, True]])
    for kind in model.graph_kinds:
        rot, _ = model.fill(torch.zeros(1, 3, 22, 3), torch.zeros(1, 3, 3), known, kind)
        assert rot.shape == (1, 3, 22, 3)
    with pytest.raises(ValueError, match="graph must be one of " + ", ".join(model.graph_kinds) + "$"):
        model.fill(torch.zeros(1, 3, 22, 3), torch.zeros(1, 3, 3), known, "spline")


def test_the_distance_term_is_the_mean_joint_distance_on_generated_frames():
    from model.net.network import SARConfig
    from model.tools.canonical import skeleton
    cfg = SARConfig(joint_dim=4, spatial_layers=1, spatial_heads=1, width=16, layers=1, heads=2)
    rng = np.random.default_rng(0)
    gt6d = torch.from_numpy(rng.normal(size=(2, 12, 22, 6)).astype(np.float32))
    gt_root = torch.from_numpy(rng.normal(size=(2, 12, 3)).astype(np.float32))
    valid = torch.zeros(2, 12, dtype=torch.bool)
    valid[:, 3:9] = True
    known = (~valid)[..., None].expand(2, 12, 23)
    shift = torch.tensor([0.03, -0.04, 0.0])  # every joint of the valid frames 5 cm off
    losses = {}
    for w in (0.0, 1.0):
        tr = T.Trainer(T.make_model(cfg, skeleton()), T.TrainConfig(dist_weight=w))
        assert tr.loss(gt6d, gt_root, gt6d, gt_root, known).item() == 0.0
        losses[w] = tr.loss(gt6d, gt_root + shift, gt6d, gt_root, known).item()
    moved = 21 / 22  # every joint but joint_Root, the Hips' parent, which the root does not move
    assert losses[1.0] - losses[0.0] == pytest.approx(0.05 * moved, rel=1e-5)


def test_slowed_windows_play_the_same_motion_at_a_lower_pace():
    rng = np.random.default_rng(1)
    q = aa_to_quat(np.cumsum(rng.normal(scale=0.05, size=(3, 9, 22, 3)), axis=1))  # (W, N, J, 4)
    r = np.arange(9)[None, :, None] * np.array([0.03, 0.0, 0.04]) + rng.normal(size=(3, 1, 3))
    sq, sr = tasks.slowed(q, r, np.array([1.0, 0.5, 0.25]))
    assert sq.shape == q.shape and sr.shape == r.shape
    np.testing.assert_allclose(sq[0], q[0], atol=1e-7)  # pace 1: unchanged
    np.testing.assert_allclose(sr[0], r[0], atol=1e-12)
    np.testing.assert_allclose(sq[1, ::2], q[1, :5], atol=1e-7)  # half pace: every frame twice
    np.testing.assert_allclose(sr[1, 1], (r[1, 0] + r[1, 1]) / 2, atol=1e-12)
    np.testing.assert_allclose(sq[2, ::4], q[2, :3], atol=1e-7)  # quarter pace: 3 frames in 9
    np.testing.assert_allclose(np.linalg.norm(sq, axis=-1), 1.0, atol=1e-9)
    step = np.linalg.norm(np.diff(sr, axis=1), axis=-1)  # the root's speed scales with the pace
    np.testing.assert_allclose(step, 0.05 * np.array([[1.0], [0.5], [0.25]]).repeat(8, 1))


def test_slow_windows_leave_the_draws_of_a_run_without_them_alone(clips):
    motion = data.load_motion(clips)
    from model.tools.canonical import skeleton
    lengths = np.diff(motion.starts)
    a = tasks.sample_batch(np.random.default_rng(3), motion, lengths, 20, 6, skeleton())
    b = tasks.sample_batch(np.random.default_rng(3), motion, lengths, 20, 6, skeleton(), slow=(0.0, 0.25))
    c = tasks.sample_batch(np.random.default_rng(3), motion, lengths, 20, 6, skeleton(), slow=(1.0, 0.25))
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    speed = [np.linalg.norm(np.diff(x[1].numpy(), axis=1), axis=-1).mean() for x in (a, c)]
    assert speed[1] < 0.9 * speed[0]  # every window slowed, to a pace in [0.25, 1]


def test_context_tasks_after_the_gap_too_and_no_draws_without_them():
    tc = T.TrainConfig(context_tasks=1.0, key_tasks=0.0, after_context=0.5)
    rng = np.random.default_rng(0)
    after = []
    for _ in range(400):
        known = tasks.sample_task(rng, tc, 96)
        before = int(np.argmin(known))  # known frames before the gap
        gap = int(np.argmax(known[before:])) + before
        tail = len(known) - gap
        assert 2 <= before <= tc.max_context and 5 <= gap - before <= tc.max_gap
        assert known[gap:].all() and len(known) <= 96  # one run of known frames after the gap
        after.append(tail)
    after = np.array(after)
    assert 0.4 < np.mean(after > 1) < 0.6 and after.max() == tc.max_context  # half, 2..10 frames
    assert set(after[after > 1]) == set(range(2, tc.max_context + 1))
    plain = T.TrainConfig(context_tasks=1.0, key_tasks=0.0)  # without them: the draws of old runs
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(50):
        k = tasks.sample_task(a, plain, 96)
        assert k[-1] and not k[-2]  # the end key alone
        b.random(), b.integers(2, plain.max_context + 1), b.integers(5, plain.max_gap + 1)
    assert a.random() == b.random()


def test_tuning_the_per_joint_terms_alone_leaves_every_other_weight_as_it_was(clips, tmp_path):
    base, _ = run(clips, "--steps", "2")
    (T.RUNS / "tiny").rename(T.RUNS / "base")
    tuned, log = run(clips, "--steps", "4", "--init", "base", "--tune", "per_joint",
                     "--partial-share", "1.0", "--lr", "0.01")
    changed = {k for k, v in tuned["model"].items() if not torch.equal(v, base["model"][k])}
    assert changed == {"net.encoder.joint_known", "net.cond.weight"}
    assert "val_partial" in log[-1]
    with pytest.raises(SystemExit, match="use all or per_joint"):
        run(clips, "--name", "other", "--steps", "1", "--tune", "joints")
