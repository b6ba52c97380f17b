"""The imitation network's hand-written backward and the flat parameter buffer (snce_nav/learn/bc_net.py)."""
import pytest
import torch
from torch.nn import functional as F

from snce_nav.learn.bc_net import DirectStep, FlatAdam, flatten_parameters, supports_fused
from snce_nav.policies.bc_policy import ImitationNetwork

torch.set_num_threads(1)


def outputs_and_grads(model, forward, state, mask, label, g_h):
    model.zero_grad(set_to_none=True)
    velocity, h = forward(model, state, mask)
    loss = F.mse_loss(velocity, label)
    if g_h is not None:
        loss = loss + (h * g_h).sum()
    loss.backward()
    return [velocity.detach(), h.detach()] + [p.grad.clone() for p in model.parameters()]


@pytest.mark.parametrize("network,humans", [(("sarl", "mlp"), 5), (("sarl", "mlp"), 3), (("sarl", "mlp"), 1),
                                            (("world", "linear"), 5)])
@pytest.mark.parametrize("with_h", [True, False])
def test_direct_step_writes_the_autograd_gradients_into_the_flat_buffer(network, humans, with_h):
    # DirectStep (no autograd graph) gives the module's velocity and h and overwrites every parameter's
    # .grad with what autograd computes, whatever the buffer held before; absent humans and a sample
    # with none present; the default network and the official one (world encoder, linear head)
    torch.manual_seed(3)
    ref, net = ImitationNetwork(*network), ImitationNetwork(*network)
    net.load_state_dict(ref.state_dict())
    flat = flatten_parameters(net.parameters())
    flat.grad.fill_(123.0)  # stale values must not leak into the result
    g = torch.Generator().manual_seed(4)
    B = 40
    state = torch.randn(B, humans, 13, generator=g)
    mask = torch.rand(B, humans, generator=g) > 0.3
    mask[0] = False
    label = torch.randn(B, 2, generator=g)
    g_h = torch.randn(B, ref.encoder.feature_dim, generator=g) * 0.1 if with_h else None
    want = outputs_and_grads(ref, lambda m, s, k: m(s, k), state, mask, label, g_h)
    step = DirectStep(net)
    velocity, h = step.forward(state, mask)
    assert not velocity.requires_grad and not h.requires_grad
    step.backward(2.0 * (velocity - label) / velocity.numel(), g_h)
    got = [velocity, h] + [p.grad for p in net.parameters()]
    names = ["velocity", "h"] + [n for n, _ in net.named_parameters()]
    for name, a, b in zip(names, got, want):
        if name in ("encoder.attention_out.bias", "encoder.attention.2.bias"):  # softmax ignores a shift: noise
            assert a.abs().max() < 1e-6 and b.abs().max() < 1e-6
            continue
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=lambda m: f"{name}: {m}")
    flat_storage = flat.grad.untyped_storage().data_ptr()
    assert all(p.grad.untyped_storage().data_ptr() == flat_storage for p in net.parameters())  # still views of flat


def test_direct_step_refuses_what_it_cannot_do():
    assert not supports_fused(ImitationNetwork("absolute")) and supports_fused(ImitationNetwork())
    assert supports_fused(ImitationNetwork("world", "linear")) and not supports_fused(ImitationNetwork("world"))
    with pytest.raises(ValueError, match="hand-written backward"):
        DirectStep(ImitationNetwork("absolute"))  # train-bc uses autograd for it
    with pytest.raises(ValueError, match=r"\.grad"):
        DirectStep(ImitationNetwork())  # no flat gradient to write into
    net = ImitationNetwork()
    flatten_parameters(net.parameters())
    with pytest.raises(RuntimeError, match="before forward"):
        DirectStep(net).backward(torch.zeros(1, 2))


def test_flat_adam_makes_torch_adams_updates_bit_for_bit():
    # the same kernel as torch.optim.Adam(fused=True), also when a schedule changes the rate, and its
    # state_dict loads into a fresh one that goes on identically
    torch.manual_seed(0)
    a, b = torch.nn.Parameter(torch.randn(300)), torch.nn.Parameter(torch.randn(40))
    a2, b2 = (torch.nn.Parameter(t.detach().clone()) for t in (a, b))
    ref = torch.optim.Adam([a, b], lr=1e-2, fused=True)
    lean = FlatAdam([a2, b2], lr=1e-2)
    sched = [torch.optim.lr_scheduler.CosineAnnealingLR(o, T_max=4) for o in (ref, lean)]
    g = torch.Generator().manual_seed(1)
    for k in range(6):
        grads = [torch.randn(300, generator=g), torch.randn(40, generator=g)]
        for params, opt in (((a, b), ref), ((a2, b2), lean)):
            for p, gr in zip(params, grads):
                p.grad = gr.clone()
            opt.step()
        for s in sched:
            s.step()
        assert torch.equal(a, a2) and torch.equal(b, b2), f"step {k}"
        if k == 2:
            fresh = FlatAdam([a2, b2], lr=1e-2)
            fresh.load_state_dict(lean.state_dict())
            fresh_sched = torch.optim.lr_scheduler.CosineAnnealingLR(fresh, T_max=4)
            fresh_sched.load_state_dict(sched[1].state_dict())
            lean, sched[1] = fresh, fresh_sched
    with pytest.raises(ValueError, match="closure"):
        lean.step(lambda: 0.0)


def test_flat_parameters_train_like_separate_ones():
    # Adam over the one flat buffer makes the same updates as Adam over the separate parameters, and the
    # modules keep their parameters, names and state_dict
    torch.manual_seed(0)
    a, b = ImitationNetwork(), ImitationNetwork()
    b.load_state_dict(a.state_dict())
    flat = flatten_parameters(b.parameters())
    assert flat.numel() == sum(p.numel() for p in a.parameters())
    assert list(a.state_dict()) == list(b.state_dict())
    opt_a = torch.optim.Adam(a.parameters(), lr=1e-2, fused=True)
    opt_b = torch.optim.Adam([flat], lr=1e-2, fused=True)
    g = torch.Generator().manual_seed(2)
    for _ in range(3):
        state, mask, label = torch.randn(16, 5, 13, generator=g), torch.ones(16, 5, dtype=torch.bool), torch.randn(16, 2, generator=g)
        for net, opt, zero in ((a, opt_a, True), (b, opt_b, False)):
            opt.zero_grad(set_to_none=zero)
            F.mse_loss(net(state, mask)[0], label).backward()
            opt.step()
    for (name, pa), pb in zip(a.named_parameters(), b.parameters()):
        torch.testing.assert_close(pb, pa, rtol=1e-5, atol=1e-6, msg=lambda m: f"{name}: {m}")
        assert pb.grad.data_ptr() != pa.grad.data_ptr()
    assert flat.grad.abs().sum() > 0  # backward accumulated into the flat gradient


def test_flatten_parameters_refuses_what_it_cannot_hold():
    with pytest.raises(ValueError, match="no parameters"):
        flatten_parameters([])
    with pytest.raises(ValueError, match="dtype"):
        flatten_parameters([torch.nn.Parameter(torch.zeros(2)), torch.nn.Parameter(torch.zeros(2, dtype=torch.float64))])
