"""model.tools.fixed_point: masked passes that start from the base reach SAR's step-by-step
generation, exactly once there are as many passes as frames it generates, and not after one."""
import torch

from model.tools.fixed_point import fixed_point
from test_network import motion, random_model


def test_enough_passes_give_the_step_by_step_fill_and_one_does_not():
    model = random_model(3)
    b, n = 2, 20
    known = torch.zeros(b, n, dtype=torch.bool)
    known[:, [0, 1, n - 1]] = True
    known[1, 8] = True  # windows with unequal known frames
    rot, root = motion(b, n, seed=4)
    with torch.no_grad():
        ref = model.fill(rot, root, known, "pipeline", 4, False)
        model.generate = fixed_point(model, n - 3)  # a chain through every generated frame
        enough = model.fill(rot, root, known, "pipeline", 4, False)
        model.generate = fixed_point(model, 1)
        once = model.fill(rot, root, known, "pipeline", 4, False)
    for r, e, o in zip(ref, enough, once):
        assert torch.allclose(r, e, atol=1e-5)
        assert not torch.allclose(r, o, atol=1e-3)
