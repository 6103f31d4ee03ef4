"""The seed each gap was filled with, kept on the action (a custom property: it is saved with the
file and undo takes it back with the keys), so that a refill or Live Fill months later makes the
same choice of variation (core.variation)."""
SEEDS = "sar_seeds"  # the action's custom property: {"first:last": seed}


def stored(action):
    """{(first key, last key): seed} of the gaps the fills of `action` wrote."""
    got = action.get(SEEDS) if action is not None else None
    return {tuple(int(x) for x in name.split(":")): int(s) for name, s in (got or {}).items()}


def store(action, keys, seed):
    """Remember `seed` for each gap between `keys`, in place of the stored gaps they overlap."""
    gaps = list(zip((int(k) for k in keys[:-1]), (int(k) for k in keys[1:])))
    keep = {g: s for g, s in stored(action).items()
            if not any(g[0] < b and a < g[1] for a, b in gaps)}
    keep.update(dict.fromkeys(gaps, int(seed)))
    action[SEEDS] = {f"{a}:{b}": s for (a, b), s in sorted(keep.items())}
