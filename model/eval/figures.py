"""Pictures for the demo and the evaluation, drawn with matplotlib from joint positions.

Positions are (T, J, 3) in metres, Y up, facing +Z (the canonical frame), so a side view plots Z
to the right and Y up.
"""
import numpy as np

from sar_addon.core.mapping import CANONICAL

CHAINS = (("Hips", "Spine", "Chest", "Neck", "Head"),
          ("Chest", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"),
          ("Chest", "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"),
          ("Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"),
          ("Hips", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"))
CHAIN_COLOURS = ("0.2", "tab:blue", "tab:red", "tab:blue", "tab:red")  # left blue, right red


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend (no display here or in CI)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot().close(fig)


def stick_strip(path, positions, frames, keys, title, every=6):
    """Side-view stick figures, one row per label of `positions`, every `every`-th frame and every
    key (titled in red). frames (T,) labels the rows' frames; keys is a collection of frames."""
    plt = pyplot()
    frames = np.asarray(frames)
    keys = set(int(k) for k in keys)
    shown = np.unique(np.concatenate([frames[::every], [k for k in keys if k in frames]]))
    fig, axes = plt.subplots(len(positions), len(shown), sharey=True, squeeze=False,
                             figsize=(0.9 * len(shown), 2.4 * len(positions)))
    hips, head = CANONICAL.index("Hips"), CANONICAL.index("Head")
    for r, (label, pos) in enumerate(positions.items()):
        for c, frame in enumerate(shown):
            ax, p = axes[r, c], pos[int(np.flatnonzero(frames == frame)[0])]
            centre = p[hips, 2]
            for chain, colour in zip(CHAINS, CHAIN_COLOURS):
                idx = [CANONICAL.index(j) for j in chain]
                ax.plot(p[idx, 2] - centre, p[idx, 1], color=colour, lw=1.5)
            ax.plot(p[head, 2] - centre, p[head, 1] + 0.1, "o", ms=6, mfc="none", color="0.2")
            ax.axhline(0.0, color="0.8", lw=0.8)
            ax.set_xlim(-0.55, 0.55)
            ax.set_ylim(-0.05, 1.9)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            is_key = int(frame) in keys
            ax.set_title(f"{'key ' if is_key else ''}{frame}", fontsize=7,
                         color="red" if is_key else "black")
            for spine in ax.spines.values():
                spine.set_color("red" if is_key else "0.85")
        axes[r, 0].set_ylabel(label, fontsize=9)
    fig.suptitle(title, fontsize=9)
    save(fig, path)


def metric_bars(path, rows, title):
    """Two bar panels, MPJPE and NPSS, one bar per method; rows: {method: {"mpjpe", "npss"}}."""
    plt = pyplot()
    names = list(rows)
    fig, axes = plt.subplots(1, 2, figsize=(11, 0.45 * len(names) + 1.5), sharey=True)
    for ax, key, unit in ((axes[0], "mpjpe", "MPJPE (m)"), (axes[1], "npss", "NPSS")):
        vals = [rows[n][key] for n in names]
        bars = ax.barh(names, vals, color=["tab:orange" if n.startswith("SAR (ours)") else "tab:gray"
                                           for n in names])
        ax.bar_label(bars, fmt="%.4f", fontsize=7, padding=2)
        ax.set_xlabel(unit + ", lower is better")
        ax.grid(axis="x", alpha=0.3)
    axes[0].invert_yaxis()
    fig.suptitle(title, fontsize=10)
    save(fig, path)


def error_curves(path, curves, title):
    """Mean joint position error at each frame of the gap, one line per method."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, curve in curves.items():
        x = np.arange(1, len(curve) + 1)
        ax.plot(x, curve, lw=2.2 if name.startswith("SAR (ours)") else 1.2, label=name)
    ax.set_yscale("log")  # zero velocity's error is an order of magnitude above the rest
    ax.set_xlabel("frame inside the gap")
    ax.set_ylabel("MPJPE (m, log scale)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, path)


def height_curves(path, truth, methods, keys, joints, title, fps=30):
    """One panel per joint: its height over time, the capture (black) against each method, keys
    as vertical lines. truth (T, J, 3); methods {label: (T, J, 3)}; joints: names in CANONICAL."""
    plt = pyplot()
    t = np.arange(len(truth)) / fps
    fig, axes = plt.subplots(len(joints), 1, figsize=(13, 2.6 * len(joints)), sharex=True)
    for ax, name in zip(np.atleast_1d(axes), joints):
        j = CANONICAL.index(name)
        for k in keys:
            ax.axvline(k / fps, color="0.85", lw=0.8)
        ax.plot(t, truth[:, j, 1], color="k", lw=1.6, label="motion capture")
        for (label, pos), colour in zip(methods.items(), ("tab:orange", "tab:blue", "tab:green")):
            ax.plot(t, pos[:, j, 1], color=colour, lw=1.1, label=label)
        ax.set_ylabel(f"{name} height (m)", fontsize=8)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("time (s); grey lines are the keys")
    fig.suptitle(title, fontsize=10)
    save(fig, path)
