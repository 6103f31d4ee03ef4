"""The PyTorch side of SAR Inbetween, one folder per stage: net (network and export), train,
eval (metrics, baselines, report) and tools (bench, demo)."""
