"""Social-NCE: samplers, masks, the loss, and gradients into the encoder."""
import math
import os
import subprocess
import sys

import pytest
import torch
from torch.nn import functional as F

from snce_nav.snce import (EventEncoder, ProjectionHead, Sampling, SocialNCE, SocialNCEConfig, info_nce,
                           random_negatives, social_negatives)

torch.set_num_threads(1)


def test_social_negatives_sit_at_comfort_distance_in_eight_directions():
    future = torch.tensor([[[[1.0, 2.0], [-3.0, 0.5]]]])  # (B=1, H=1, N=2, 2)
    neg, mask = social_negatives(future, torch.ones(1, 2, dtype=torch.bool), comfort_distance=0.6, noise=0.0)
    assert neg.shape == (1, 1, 16, 2) and mask.shape == (1, 1, 16) and mask.all()
    d = (neg[0, 0, :8] - future[0, 0, 0]).norm(dim=-1)
    torch.testing.assert_close(d, torch.full((8,), 0.6))
    angles = torch.atan2(*(neg[0, 0, :8] - future[0, 0, 0]).flip(-1).T) % (2 * math.pi)
    torch.testing.assert_close(angles.sort().values, torch.arange(8) * math.pi / 4, atol=1e-5, rtol=0)


def test_absent_agents_give_masked_negatives_not_fake_ones():
    future = torch.zeros(2, 3, 4, 2)
    present = torch.tensor([[True, True, False, False], [True, False, True, False]])
    _, mask = social_negatives(future, present)
    assert mask.shape == (2, 3, 32)
    assert mask[0].sum() == 3 * 16 and mask[1, :, 8:16].sum() == 0


def test_random_negatives_lie_in_the_annulus():
    g = torch.Generator().manual_seed(0)
    robot = torch.randn(50, 4, 2, generator=g)
    neg, mask = random_negatives(robot, num=10, generator=g)
    r = (neg - robot[:, :, None]).norm(dim=-1)
    assert neg.shape == (50, 4, 10, 2) and mask.all()
    assert r.min() >= 0.6 - 1e-6 and r.max() <= 2.6 + 1e-6


def unit(v):
    return F.normalize(torch.tensor(v, dtype=torch.float32), dim=-1)


def test_loss_is_smallest_when_the_positive_is_the_nearest_key():
    q = unit([[1.0, 0.0]])
    near, far = unit([1.0, 0.1]), unit([0.0, 1.0])
    ones_p = torch.ones(1, 1, dtype=torch.bool)
    ones_n = torch.ones(1, 1, 1, dtype=torch.bool)
    good = info_nce(q, near[None, None], far[None, None, None], ones_p, ones_n)
    bad = info_nce(q, far[None, None], near[None, None, None], ones_p, ones_n)
    assert good < bad
    # exact value: -log(e^{s+/t} / (e^{s+/t} + e^{s-/t}))
    s_pos, s_neg = float(q[0] @ near), float(q[0] @ far)
    expected = -math.log(math.exp(s_pos / 0.1) / (math.exp(s_pos / 0.1) + math.exp(s_neg / 0.1)))
    assert good.item() == pytest.approx(expected, abs=1e-6)


def test_masked_keys_do_not_enter_the_loss():
    g = torch.Generator().manual_seed(1)
    q = F.normalize(torch.randn(4, 8, generator=g), dim=-1)
    kp = F.normalize(torch.randn(4, 3, 8, generator=g), dim=-1)
    kn = F.normalize(torch.randn(4, 3, 5, 8, generator=g), dim=-1)
    pm = torch.ones(4, 3, dtype=torch.bool)
    nm = torch.ones(4, 3, 5, dtype=torch.bool)
    nm[:, :, 4] = False
    base = info_nce(q, kp, kn, pm, nm)
    kn2 = kn.clone()
    kn2[:, :, 4] = q[:, None]  # a masked negative equal to the query would dominate if it counted
    assert info_nce(q, kp, kn2, pm, nm) == pytest.approx(base.item())
    assert info_nce(q, kp, kn[:, :, :4], pm, nm[:, :, :4]) == pytest.approx(base.item())
    # a horizon past the episode end: its positive adds no term and its negatives leave the others
    pm2 = pm.clone()
    pm2[:, 2] = False
    only_two = info_nce(q, kp[:, :2], kn[:, :2], pm[:, :2], nm[:, :2])
    assert info_nce(q, kp, kn, pm2, nm) == pytest.approx(only_two.item())


def test_across_horizon_pairing_adds_the_other_horizons_negatives():
    g = torch.Generator().manual_seed(2)
    q = F.normalize(torch.randn(3, 8, generator=g), dim=-1)
    kp = F.normalize(torch.randn(3, 2, 8, generator=g), dim=-1)
    kn = F.normalize(torch.randn(3, 2, 4, 8, generator=g), dim=-1)
    pm, nm = torch.ones(3, 2, dtype=torch.bool), torch.ones(3, 2, 4, dtype=torch.bool)
    assert info_nce(q, kp, kn, pm, nm, across_horizons=True) > info_nce(q, kp, kn, pm, nm, across_horizons=False)


@pytest.mark.parametrize("sampling", [Sampling.SOCIAL, Sampling.RANDOM])
def test_gradients_flow_into_the_encoder(sampling):
    g = torch.Generator().manual_seed(3)
    encoder = torch.nn.Linear(6, 16)
    snce = SocialNCE(16, SocialNCEConfig(sampling=sampling))
    x = torch.randn(32, 6, generator=g)
    h = encoder(x)
    loss = snce(h, torch.randn(32, 4, 2, generator=g), torch.randn(32, 4, 5, 2, generator=g),
                torch.ones(32, 4, dtype=torch.bool), torch.ones(32, 5, dtype=torch.bool), generator=g)
    loss.backward()
    assert torch.isfinite(loss)
    assert encoder.weight.grad is not None and encoder.weight.grad.abs().sum() > 0
    assert snce.event_encoder.spatial.weight.grad.abs().sum() > 0


def test_training_the_heads_lowers_the_loss_on_a_learnable_task():
    # the robot's future is a function of h: the query can learn to point at it, away from the humans
    g = torch.Generator().manual_seed(4)
    snce = SocialNCE(4, SocialNCEConfig(temperature=0.2))
    opt = torch.optim.Adam(snce.parameters(), lr=3e-3)
    B = 256
    h = torch.randn(B, 4, generator=g)
    robot = h[:, None, :2].repeat(1, 4, 1) * torch.arange(1, 5)[None, :, None] * 0.5
    humans = robot[:, :, None] + torch.randn(B, 4, 3, 2, generator=g) * 2
    fm, hm = torch.ones(B, 4, dtype=torch.bool), torch.ones(B, 3, dtype=torch.bool)
    first = snce(h, robot, humans, fm, hm, generator=g).item()
    for _ in range(300):
        opt.zero_grad()
        loss = snce(h, robot, humans, fm, hm, generator=g)
        loss.backward()
        opt.step()
    assert loss.item() < 0.6 * first


def test_heads_embed_on_the_unit_sphere():
    q = ProjectionHead(10)(torch.randn(5, 10))
    k = EventEncoder()(torch.randn(5, 4, 2), torch.arange(1, 5.0)[None])
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(5))
    torch.testing.assert_close(k.norm(dim=-1), torch.ones(5, 4))
    assert q.shape == (5, 8) and k.shape == (5, 4, 8)


@pytest.mark.parametrize("across", [True, False])
@pytest.mark.parametrize("sampling", [Sampling.SOCIAL, Sampling.RANDOM])
@pytest.mark.parametrize("event_encoder,horizons", [("joint", (1, 2, 3, 4)), ("official", (1, 2, 3, 4)),
                                                    ("official", (4,))])
def test_compiled_key_kernel_matches_autograd(across, sampling, event_encoder, horizons):
    # same loss and same gradient for every parameter (encoder included), with masked horizons and agents;
    # the official encoder with several horizons (its time branch: the deeper kernel) and with one (its
    # spatial encoder: the joint kernel's form)
    H = len(horizons)

    def run(fused):
        torch.manual_seed(7)
        encoder = torch.nn.Linear(6, 16)
        snce = SocialNCE(16, SocialNCEConfig(sampling=sampling, temperature=0.15, across_horizons=across,
                                             fused=fused, event_encoder=event_encoder, horizons=horizons,
                                             event_hidden_dim=8 if event_encoder == "official" else 16,
                                             random_noise=event_encoder == "official"))
        g = torch.Generator().manual_seed(8)
        B = 48
        fm = torch.rand(B, H, generator=g) > 0.25
        fm[0] = False  # a sample with no valid horizon adds nothing
        hm = torch.rand(B, 5, generator=g) > 0.2
        loss = snce(encoder(torch.randn(B, 6, generator=g)), torch.randn(B, H, 2, generator=g),
                    torch.randn(B, H, 5, 2, generator=g) * 2, fm, hm, generator=g)
        loss.backward()
        grads = [p.grad for p in list(encoder.parameters()) + list(snce.parameters())]
        return loss.detach(), grads

    loss_ref, grads_ref = run(False)
    loss_fused, grads_fused = run(True)
    torch.testing.assert_close(loss_fused, loss_ref, rtol=1e-5, atol=1e-6)
    assert len(grads_ref) == len(grads_fused) and all(g is not None for g in grads_fused)
    for a, b in zip(grads_fused, grads_ref):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_compiled_key_kernel_keeps_the_no_key_case_finite():
    # every horizon past the episode end: no positive, the loss is 0 and gradients are 0, not NaN
    snce = SocialNCE(8, SocialNCEConfig(fused=True))
    h = torch.randn(4, 8, requires_grad=True)
    loss = snce(h, torch.randn(4, 4, 2), torch.randn(4, 4, 5, 2), torch.zeros(4, 4, dtype=torch.bool),
                torch.ones(4, 5, dtype=torch.bool))
    loss.backward()
    assert loss.item() == 0.0 and torch.isfinite(h.grad).all() and h.grad.abs().sum() == 0


@pytest.mark.parametrize("event_encoder", ["joint", "official"])
def test_compiled_key_kernel_gives_the_same_numbers_on_any_number_of_threads(event_encoder):
    # the batch is cut into fixed pieces whose sums are added in a fixed order: 1 thread or all cores,
    # bit for bit the same loss and gradients
    import numba

    def run():
        torch.manual_seed(3)
        snce = SocialNCE(8, SocialNCEConfig(fused=True, event_encoder=event_encoder))
        h = torch.randn(37, 8, requires_grad=True)  # not a multiple of the pieces
        g = torch.Generator().manual_seed(4)
        loss = snce(h, torch.randn(37, 4, 2, generator=g), torch.randn(37, 4, 5, 2, generator=g) * 2,
                    torch.rand(37, 4, generator=g) > 0.2, torch.rand(37, 5, generator=g) > 0.2, generator=g)
        loss.backward()
        return [loss.detach(), h.grad] + [p.grad for p in snce.parameters()]

    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run()
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        every = run()
    finally:
        numba.set_num_threads(before)
    assert all(torch.equal(a, b) for a, b in zip(one, every))


_KERNEL_RUN = """
import sys, torch
from snce_nav.snce import SocialNCE, SocialNCEConfig
out = []
for encoder in ("joint", "official"):  # both kernels
    torch.manual_seed(3)
    snce = SocialNCE(8, SocialNCEConfig(fused=True, event_encoder=encoder))
    h = torch.randn(64, 8, requires_grad=True)
    g = torch.Generator().manual_seed(4)
    loss = snce(h, torch.randn(64, 4, 2, generator=g), torch.randn(64, 4, 5, 2, generator=g) * 2,
                torch.rand(64, 4, generator=g) > 0.2, torch.rand(64, 5, generator=g) > 0.2, generator=g)
    loss.backward()
    out += [loss.detach(), h.grad] + [p.grad for p in snce.parameters()]
torch.save(out, sys.argv[1])
"""


def test_compiled_key_kernel_gives_the_same_numbers_compiled_or_from_its_cache(tmp_path):
    # a fresh tree compiles the kernel, later processes load it from numba's cache: the same numbers
    # either way (a run's results must not depend on whether the cache was warm)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    for name, threads in (("compiled", "1"), ("cached", "2")):
        done = subprocess.run([sys.executable, "-c", _KERNEL_RUN, str(tmp_path / f"{name}.pt")], timeout=300,
                              env={**env, "NUMBA_NUM_THREADS": threads}, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
    assert any((tmp_path / "cache").rglob("*.nbc"))  # the second process had a cache to load
    compiled, cached = (torch.load(tmp_path / f"{n}.pt", weights_only=True) for n in ("compiled", "cached"))
    assert all(torch.equal(a, b) for a, b in zip(compiled, cached))
