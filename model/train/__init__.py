"""Training: the motion data and its cache, the training loop, and its distributed launch."""
