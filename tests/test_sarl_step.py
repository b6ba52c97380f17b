"""The fused SARL update (``train-sarl --update fused`` and ``--update onednn``): its gradients and steps against
torch's autograd and SGD, the flat parameters it leaves behind, oneDNN's products against torch's, and a fused
training run repeated bit for bit."""
from __future__ import annotations

import copy

import pytest
import torch
from torch.nn import functional as F

from snce_nav.policies import layers
from snce_nav.policies.sarl import SarlValueNetwork
from snce_nav.rl.sarl import Args, train
from snce_nav.rl.sarl_step import FusedSgdStep, make_optimizer, target_pass, update

torch.set_num_threads(1)


def _batch(gen: torch.Generator, B: int = 24, N: int = 5, drop: float = 0.0) -> dict[str, torch.Tensor]:
    mask = torch.rand(B, N, generator=gen) >= drop
    return {"state": torch.randn(B, N, 13, generator=gen), "mask": mask, "value": torch.randn(B, generator=gen)}


# 24 states: every product through torch's BLAS; 200: the per-human ones large enough for oneDNN
@pytest.mark.parametrize("products,B", [("torch", 24), ("onednn", 200)])
@pytest.mark.parametrize("drop", [0.0, 0.3])
def test_fused_gradients_equal_autograds_with_absent_humans_and_an_empty_state(drop, products, B):
    torch.manual_seed(0)
    model = SarlValueNetwork()
    batch = _batch(torch.Generator().manual_seed(1), B=B, drop=drop)
    batch["mask"][5] = False  # a state without any human: all attention weights 0
    loss = F.mse_loss(model(batch["state"], batch["mask"]), batch["value"])
    model.zero_grad()
    loss.backward()
    expected = {name: p.grad.clone() for name, p in model.named_parameters()}
    step = FusedSgdStep(model, lr=0.01, momentum=0.9, products=products)
    fused_loss = step.gradients(batch["state"], batch["mask"], batch["value"])
    assert fused_loss == pytest.approx(loss.item(), rel=1e-6)
    names = [name for name, _ in model.named_parameters()]
    assert len(step.grad_views) == len(names)
    for name, grad in zip(names, step.grad_views):
        # relative to the entry's size; the attention's last bias has gradient 0 (a softmax ignores a shift),
        # so both hold rounding noise there
        scale = float(expected[name].abs().max())
        assert float((grad - expected[name]).abs().max()) <= 1e-5 * scale + 1e-9, name


def test_fused_steps_follow_torch_sgd_with_momentum_to_float_rounding():
    torch.manual_seed(0)
    fused_model = SarlValueNetwork()
    torch_model = copy.deepcopy(fused_model)
    optimizer = make_optimizer(torch_model, "sgd", 0.01, 0.9)
    step = FusedSgdStep(fused_model, lr=0.01, momentum=0.9)
    gen = torch.Generator().manual_seed(2)
    for _ in range(30):
        batch = _batch(gen, drop=0.1)
        assert step(batch) == pytest.approx(update(torch_model, optimizer, batch), rel=1e-4, abs=1e-7)
    for (name, a), b in zip(fused_model.state_dict().items(), torch_model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=name)
    # the parameters are views of the step's flat tensor, and the model still computes as usual with them
    assert all(p.data_ptr() >= step.flat.data_ptr() for p in fused_model.parameters())
    x = _batch(gen)
    torch.testing.assert_close(fused_model(x["state"], x["mask"]), torch_model(x["state"], x["mask"]),
                               rtol=1e-4, atol=1e-5)


def test_onednn_products_agree_with_torchs_and_take_only_the_large_ones():
    assert layers.onednn_available()  # the pinned torch has oneDNN's linear op
    gen = torch.Generator().manual_seed(3)
    for rows, inner, out in [(2560, 150, 100), (500, 100, 200), (3, 13, 150), (500, 100, 1)]:
        x, w, b = torch.randn(rows, inner, generator=gen), torch.randn(out, inner, generator=gen), torch.randn(out)
        assert layers._onednn_takes(rows, inner, out) == (rows >= layers.ONEDNN_MIN_ROWS and out >= 8)
        torch.testing.assert_close(layers.onednn_linear(x, w, b), F.linear(x, w, b), rtol=1e-5, atol=1e-4)
        torch.testing.assert_close(layers.onednn_linear(x.view(rows, 1, inner), w[:, :inner]),
                                   F.linear(x.view(rows, 1, inner), w), rtol=1e-5, atol=1e-4)
        torch.testing.assert_close(layers.onednn_mm(x.t(), x), x.t() @ x, rtol=1e-5, atol=1e-2)
    # the target pass through oneDNN computes the network's values, and follows copies into the network
    model, target = SarlValueNetwork(), SarlValueNetwork()
    value = target_pass(target, "onednn")
    assert target_pass(target, "fused") is target
    batch = _batch(gen, B=300, drop=0.2)
    target.load_state_dict(model.state_dict())
    with torch.inference_mode():
        torch.testing.assert_close(value(batch["state"], batch["mask"]), model(batch["state"], batch["mask"]),
                                   rtol=1e-5, atol=1e-5)


def test_a_fused_training_run_repeats_bit_for_bit_and_saves_compact_checkpoints(tmp_path):
    common = dict(quick=True, il_epochs=2, rl_episodes=12, val_episodes=0, test_episodes=0, update="fused")
    train(Args(checkpoint=str(tmp_path / "a.pt"), **common), progress=False)
    train(Args(checkpoint=str(tmp_path / "b.pt"), **common), progress=False)
    a, b = (torch.load(tmp_path / name, weights_only=True) for name in ("a.pt", "b.pt"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # each entry has its own storage, not the whole flat parameter tensor
    assert all(v.untyped_storage().nbytes() == v.numel() * v.element_size() for v in a.values())
    plain = train(Args(checkpoint=str(tmp_path / "c.pt"), **{**common, "update": "autograd"}), progress=False)
    c = torch.load(tmp_path / "c.pt", weights_only=True)
    assert not all(torch.equal(a[k], c[k]) for k in a)  # the same recipe, other float rounding
    assert plain["config"]["update"] == "autograd"


def test_an_onednn_training_run_repeats_bit_for_bit(tmp_path):
    common = dict(quick=True, il_epochs=2, rl_episodes=12, val_episodes=0, test_episodes=0, update="onednn",
                  parallel_envs=8)
    train(Args(checkpoint=str(tmp_path / "a.pt"), **common), progress=False)
    card = train(Args(checkpoint=str(tmp_path / "b.pt"), **common), progress=False)
    a, b = (torch.load(tmp_path / name, weights_only=True) for name in ("a.pt", "b.pt"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert card["config"]["update"] == "onednn" and "--update onednn" in card["command"]


@pytest.mark.parametrize("how", ["fused", "onednn"])
def test_fused_update_is_refused_with_adam_and_unknown_names(how):
    with pytest.raises(ValueError, match=f"--update {how}"):
        Args(update=how, optimizer="adam").resolved()
    with pytest.raises(ValueError, match="--update must be"):
        Args(update="jit").resolved()
