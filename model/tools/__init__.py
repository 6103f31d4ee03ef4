"""Tools around the model: the benchmark, the first-run demo and the canonical skeleton in code."""
