"""Training end to end on a tiny synthetic dataset: checkpoints, logs, and an exact resume."""
import json

import numpy as np
import pytest
import torch

from model.train import data
from model.net import export
from model.net.network import SARConfig
from model.net.build import make_model
from model.train import tasks
from model.train import trainer as T
from model.train.config import TrainConfig
from model.train.objective import Objective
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


def killed_after_step_4(folder, *extra):
    """A run of `extra` killed just after its step-4 checkpoint (TINY validates every 2 steps)."""
    real_lr = T.lr_at

    def interrupted(step, tc):
        if step == 4:
            raise KeyboardInterrupt
        return real_lr(step, tc)

    T.lr_at = interrupted
    try:
        with pytest.raises(KeyboardInterrupt):
            run(folder, *extra)
    finally:
        T.lr_at = real_lr


def test_resumed_training_equals_an_uninterrupted_run(clips):
    whole, whole_log = run(clips, "--steps", "6", "--tf-fraction", "0.5")
    assert whole["step"] == 6 and whole["config"]["net"]["width"] == 16
    assert [r["step"] for r in whole_log] == list(range(6))
    assert "smooth" in whole_log[-2] and "val_mpjpe" in whole_log[-1]  # step two ran, and validation
    (T.RUNS / "tiny").rename(T.RUNS / "whole")

    killed_after_step_4(clips, "--steps", "6", "--tf-fraction", "0.5")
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
    model = make_model(SARConfig(**base["config"]["net"]), data.load_motion(clips).skeleton)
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
    """sar_addon GRAPHS is the list: the campaign draws each graph the add-on fills with,
    build_graph knows it and names it, and the model accepts it, "parallel" and "smoothing"."""
    from model.net import graph as G
    from model.net.network import SARConfig
    from model.tools.canonical import skeleton
    from model.train.config import read_recipe
    from sar_addon.core.models import GRAPHS
    shares = read_recipe("campaign")["train"]["graph_shares"]
    assert {"pipeline", "pairs", "binary", "ar"} <= set(shares) <= set(GRAPHS)
    assert abs(sum(shares.values()) - 1) < 1e-12 and G.KINDS is GRAPHS
    with pytest.raises(ValueError, match="; use one of " + ", ".join(GRAPHS) + "$"):
        G.build_graph([True, False, True], "spline")
    model = make_model(SARConfig(joint_dim=4, spatial_layers=1, spatial_heads=1, width=16,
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
        tr = Objective(make_model(cfg, skeleton()), TrainConfig(dist_weight=w))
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


def test_a_zero_slow_share_leaves_every_window_at_its_pace(clips):
    motion = data.load_motion(clips)
    from model.tools.canonical import skeleton
    lengths = np.diff(motion.starts)
    a = tasks.sample_batch(np.random.default_rng(3), motion, lengths, 20, 6, skeleton())
    b = tasks.sample_batch(np.random.default_rng(3), motion, lengths, 20, 6, skeleton(), slow=(0.0, 0.25))
    c = tasks.sample_batch(np.random.default_rng(3), motion, lengths, 20, 6, skeleton(), slow=(1.0, 0.25))
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    speed = [np.linalg.norm(np.diff(x[1].numpy(), axis=1), axis=-1).mean() for x in (a, c)]
    assert speed[1] < 0.9 * speed[0]  # every window slowed, to a pace in [0.25, 1]


def test_context_tasks_after_the_gap_too():
    tc = TrainConfig(context_tasks=1.0, key_tasks=0.0, after_context=0.5)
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
    plain = TrainConfig(context_tasks=1.0, key_tasks=0.0)  # without them, the end key alone
    rng = np.random.default_rng(5)
    for _ in range(50):
        k = tasks.sample_task(rng, plain, 96)
        assert k[-1] and not k[-2]


def test_long_tasks_have_one_gap_beyond_max_gap_within_the_window():
    tc = TrainConfig(max_gap=60, long_gap=120)
    rng = np.random.default_rng(2)
    gaps = []
    for _ in range(300):
        known = tasks.long_task(rng, tc, 128)
        keys = np.flatnonzero(known)
        inner = np.diff(keys)
        assert len(known) <= 128 and known[0] and known[-1] and (inner > 1).sum() == 1
        gaps.append(inner.max() - 1)
    assert min(gaps) > 60 and max(gaps) <= 120 and max(gaps) > 110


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


def recipe(tmp_path, text):
    path = tmp_path / "recipe.toml"
    path.write_text(text)
    return str(path)


def test_a_recipe_file_is_the_run_and_a_misspelt_key_is_refused(clips, tmp_path):
    """A recipe's fields reach the run and its checkpoint; a command-line option overrides one;
    a resumed run reads its recipe from its checkpoint, not from the file."""
    path = recipe(tmp_path, '[net]\nmax_frames = 64\nwidth = 8\n[train]\nhitch_weight = 2.0\n'
                            'steps = 2\n[train.graph_shares]\npairs = 0.5\nar = 0.5\n')
    state, _ = run(clips, "--config", path, "--dist-weight", "0.1")  # TINY's --net-width 16 wins
    assert state["config"]["net"]["max_frames"] == 64 and state["config"]["net"]["width"] == 16
    assert state["config"]["train"]["hitch_weight"] == 2.0
    assert state["config"]["train"]["dist_weight"] == 0.1
    assert state["config"]["train"]["graph_shares"] == {"pairs": 0.5, "ar": 0.5}
    resumed, _ = run(clips, "--config", recipe(tmp_path, "[train]\nsteps = 3\n"), "--steps", "3")
    assert resumed["config"]["train"]["hitch_weight"] == 2.0 and resumed["step"] == 3
    with pytest.raises(SystemExit, match="unknown keys net.widht, train.stpes"):
        run(clips, "--name", "bad", "--config", recipe(tmp_path, "[net]\nwidht = 8\n[train]\nstpes = 1\n"))
    with pytest.raises(SystemExit, match="graph_shares .* add up to 1"):
        run(clips, "--name", "bad2", "--config", recipe(tmp_path, "[train.graph_shares]\nar = 0.5\n"))
    with pytest.raises(SystemExit, match="no such recipe"):
        run(clips, "--name", "bad3", "--config", str(tmp_path / "none.toml"))


def test_a_budget_stops_at_a_checkpoint_and_the_same_command_resumes_it_exactly(clips, capsys):
    whole, _ = run(clips, "--steps", "5", "--tf-fraction", "0.4")
    (T.RUNS / "tiny").rename(T.RUNS / "whole")
    stopped, _ = run(clips, "--steps", "5", "--tf-fraction", "0.4", "--budget", "1s")
    assert stopped["step"] < 5 and "the same command resumes" in capsys.readouterr().out
    resumed, log = run(clips, "--steps", "5", "--tf-fraction", "0.4")
    assert resumed["step"] == 5 and [r["step"] for r in log] == list(range(5))
    for k, v in whole["model"].items():
        assert torch.equal(v, resumed["model"][k]), k
    with pytest.raises(SystemExit, match="--budget 2d"):
        run(clips, "--name", "other", "--budget", "2d")


def test_a_run_with_a_latent_learns_its_posterior_and_logs_variety(clips):
    state, log = run(clips, "--steps", "4", "--tf-fraction", "0.5", "--net-latent", "3",
                     "--latent-share", "1.0", "--lr", "0.01")
    assert state["model"]["net.latent_in"].shape == (3, 16)
    assert all("kl" in r for r in log) and log[-1]["kl"] > 0
    assert {"val_sample", "val_spread"} <= set(log[-1]) and log[-1]["val_spread"] > 0
    fresh = make_model(SARConfig(**state["config"]["net"]), data.load_motion(clips).skeleton)
    assert not torch.equal(fresh.state_dict()["net.posterior.2.weight"],
                           state["model"]["net.posterior.2.weight"])  # the posterior trained


def test_a_carried_checkpoint_resumes_a_run_on_a_machine_without_its_folder(clips, tmp_path):
    """--carry keeps a compact copy beside the repository; with the run folder gone (a new
    machine) the same command resumes from it, its log whole, near the uninterrupted run."""
    whole, _ = run(clips, "--steps", "6", "--tf-fraction", "0.5")
    (T.RUNS / "tiny").rename(T.RUNS / "whole")
    carry = tmp_path / "carry"
    killed_after_step_4(clips, "--steps", "6", "--tf-fraction", "0.5", "--carry", str(carry))
    small = torch.load(carry / "tiny.pt", weights_only=False)
    moments = [v for s in small["optim"]["state"].values() for v in s.values() if v.dim()]
    assert moments and all(v.dtype == torch.bfloat16 for v in moments)
    import shutil
    shutil.rmtree(T.RUNS / "tiny")  # the new machine: SAR_RUNS is empty
    resumed, log = run(clips, "--carry", str(carry))
    assert resumed["step"] == 6 and [r["step"] for r in log] == list(range(6))
    for k, v in whole["model"].items():
        assert torch.allclose(v, resumed["model"][k], atol=2e-3), k


def test_a_step_under_batch_frames_takes_fewer_long_windows_split_over_its_processes():
    tc = TrainConfig(batch=64, batch_frames=2048)
    assert T.batch_size(TrainConfig(batch=64), 120, 1) == 64  # unset: the batch at every length
    assert [T.batch_size(tc, n, 1) for n in (16, 32, 64, 128, 400)] == [64, 64, 32, 16, 8]
    assert [T.batch_size(tc, n, 3) for n in (16, 100, 128)] == [63, 18, 15]
