"""adam_per_net against Adam written out by hand (Kingma & Ba, Algorithm 1) with the per-net lr schedule."""

import numpy as np
import pytest
import torch
from torch import nn

from psvh.stages.optim import adam_per_net


def hand_adam(w0: np.ndarray, grads: list[np.ndarray], lrs: list[float], b1=0.9, b2=0.999, eps=1e-8):
    """float64 Adam: m, v moments, bias-corrected, one lr per step."""
    w, m, v = w0.astype(np.float64).copy(), np.zeros_like(w0, np.float64), np.zeros_like(w0, np.float64)
    for t, (g, lr) in enumerate(zip(grads, lrs), start=1):
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        w = w - lr * (m / (1 - b1 ** t)) / (np.sqrt(v / (1 - b2 ** t)) + eps)
    return w


def test_fused_adam_with_step_schedule_matches_hand_written_adam():
    torch.manual_seed(0)
    nets = {"vnet": nn.Linear(5, 3), "snet": nn.Linear(4, 2)}
    start = {n: [p.detach().double().numpy().copy() for p in net.parameters()] for n, net in nets.items()}
    optim = adam_per_net(nets, {"vnet": 1e-2, "snet": 3e-3}, {"vnet": [3], "snet": []}, gamma=0.1)
    opt, sched = optim["optimizer"], optim["lr_scheduler"]["scheduler"]
    assert opt.defaults["fused"] is True  # every parameter is a float CPU tensor
    rng = np.random.default_rng(1)
    grads = {n: [] for n in nets}
    for _ in range(6):
        for name, net in nets.items():
            step = [rng.normal(size=p.shape).astype(np.float32) for p in net.parameters()]
            grads[name].append(step)
            for p, g in zip(net.parameters(), step):
                p.grad = torch.from_numpy(g)
        opt.step()
        sched.step()
    lrs = {"vnet": [1e-2] * 3 + [1e-3] * 3, "snet": [3e-3] * 6}  # vnet ÷10 from its milestone at step 3 on
    for name, net in nets.items():
        for i, p in enumerate(net.parameters()):
            expected = hand_adam(start[name][i], [g[i].astype(np.float64) for g in grads[name]], lrs[name])
            np.testing.assert_allclose(p.detach().double().numpy(), expected, rtol=0, atol=2e-6)


def test_adam_falls_back_to_the_loops_where_fusing_is_not_allowed():
    with torch.device("meta"):  # no fused kernel for this device: torch's per-tensor loops instead
        net = nn.Linear(2, 2)
    assert adam_per_net({"vnet": net}, {"vnet": 1e-3}, {})["optimizer"].defaults["fused"] is False
    with pytest.raises(ValueError, match="no learning rate"):
        adam_per_net({"vnet": net}, {}, {})
