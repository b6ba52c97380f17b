"""The imitation network's hand-written backward and the flat parameter buffer (snce_nav/learn/fused_net.py)."""
import pytest
import torch
from torch.nn import functional as F

from snce_nav.learn.fused_net import flatten_parameters, fused_forward, supports_fused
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


@pytest.mark.parametrize("humans", [5, 3, 1])
@pytest.mark.parametrize("with_h", [True, False])
def test_fused_forward_and_gradients_match_autograd(humans, with_h):
    # the same velocity, joint feature and gradient of every parameter, with absent humans and a sample
    # with none present
    torch.manual_seed(0)
    model = ImitationNetwork()
    g = torch.Generator().manual_seed(1)
    B = 50
    state = torch.randn(B, humans, 13, generator=g)
    mask = torch.rand(B, humans, generator=g) > 0.3
    mask[0] = False
    mask[1] = True
    label = torch.randn(B, 2, generator=g)
    g_h = torch.randn(B, model.encoder.feature_dim, generator=g) * 0.1 if with_h else None
    ref = outputs_and_grads(model, lambda m, s, k: m(s, k), state, mask, label, g_h)
    got = outputs_and_grads(model, fused_forward, state, mask, label, g_h)
    names = ["velocity", "h"] + [n for n, _ in model.named_parameters()]
    for name, a, b in zip(names, got, ref):
        if name == "encoder.attention_out.bias":  # softmax ignores a shift: its gradient is rounding noise
            assert a.abs().max() < 1e-6 and b.abs().max() < 1e-6
            continue
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=lambda m: f"{name}: {m}")


def test_other_encoders_fall_back_to_autograd():
    model = ImitationNetwork("absolute")
    assert not supports_fused(model) and supports_fused(ImitationNetwork())
    state, mask = torch.randn(4, 5, 13), torch.ones(4, 5, dtype=torch.bool)
    a, b = fused_forward(model, state, mask), model(state, mask)
    assert all(torch.equal(x, y) for x, y in zip(a, b))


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
