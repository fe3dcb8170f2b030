"""Contract tests of the three shipped policies (tiny configs, CPU, a few seconds)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from remac_ft.checkpoint import load_policy, save_policy
from remac_ft.policies import (ACTConfig, ACTPolicy, DiffusionConfig, DiffusionPolicy, FlowConfig, FlowPolicy,
                               ShapeMeta, build_policy, policy_class, residual)
from remac_ft.policies.normalize import KEYS

S, D, P, B = 35, 14, 8, 3
SM = ShapeMeta(state_dim=S, action_dim=D)
TINY = dict(chunk_size=P, dim=32, num_heads=4)


def make(kind: str, shape_meta: ShapeMeta = SM, **kw):
    torch.manual_seed(0)
    if kind == "flow":
        return FlowPolicy(FlowConfig(**TINY, num_layers=1, num_steps=4, **kw), shape_meta)
    if kind == "diffusion":
        return DiffusionPolicy(DiffusionConfig(**TINY, num_layers=1, num_steps=4, **kw), shape_meta)
    return ACTPolicy(ACTConfig(**TINY, vae_layers=1, encoder_layers=1, decoder_layers=1, **kw), shape_meta)


def batch(b: int = B, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(b, S, generator=g)}, torch.randn(b, P, D, generator=g)


KINDS = ["flow", "diffusion", "act"]



def perturb_zero_init(policy: nn.Module) -> None:
    """adaLN-Zero makes block gradients exactly zero at init; give the gates a value."""
    with torch.no_grad():
        for name, mod in policy.named_modules():
            if "adaLN_modulation" in name and isinstance(mod, nn.Linear):
                mod.weight.normal_(0, 0.05)
                mod.bias.normal_(0, 0.05)


def model_input(policy, fn):
    """Run fn() and capture the noisy chunk x fed to the backbone's in-projection."""
    seen = []
    h = policy.net.in_proj.register_forward_hook(lambda m, inp, out: seen.append(inp[0].detach().clone()))
    try:
        out = fn()
    finally:
        h.remove()
    return seen, out


# ---------------------------------------------------------------- training_terms

@pytest.mark.parametrize("kind", KINDS)
def test_training_terms_shapes_and_noise_replay(kind):
    p = make(kind).eval()  # eval: ACT's dropout would otherwise differ between the calls
    obs, a = batch()
    tt = p.training_terms(obs, a)
    assert tt.pred.shape == tt.target.shape == (B, P, D)
    assert tt.norm == ("l1" if kind == "act" else "l2")
    assert residual(tt.pred, tt.target, tt.norm).shape == (B, P)
    expected_noise = {"flow": {"eps": (B, P, D), "t": (B,)}, "diffusion": {"eps": (B, P, D), "k": (B,)},
                      "act": {"z_eps": (B, 32)}}[kind]
    assert {k: tuple(v.shape) for k, v in tt.noise.items()} == expected_noise
    if kind == "act":
        assert tt.extra.shape == (B,) and tt.logs["kl"].shape == (B,)
        assert torch.allclose(tt.extra, p.config.kl_weight * tt.logs["kl"])
        assert (tt.logs["kl"] >= 0).all()
    else:
        assert tt.extra is None
    if kind == "diffusion":
        assert tt.noise["k"].dtype == torch.long
    replay = p.training_terms(obs, a, noise=tt.noise)
    assert torch.equal(replay.pred, tt.pred) and torch.equal(replay.target, tt.target)
    fresh = p.training_terms(obs, a)
    assert not torch.equal(fresh.pred, tt.pred)  # the noise does matter


@pytest.mark.parametrize("kind", KINDS)
def test_backward_reaches_every_parameter(kind):
    p = make(kind).train()
    obs, a = batch()
    tt = p.training_terms(obs, a, delay=torch.tensor([0, 2, 3]))
    loss = residual(tt.pred, tt.target, tt.norm).mean() + (tt.extra.mean() if tt.extra is not None else 0)
    loss.backward()
    missing = [n for n, q in p.named_parameters() if q.grad is None]
    assert not missing, f"parameters without a gradient: {missing}"
    if kind != "act":  # with adaLN gates at zero the block grads are exactly 0: open them
        p.zero_grad(set_to_none=True)
        perturb_zero_init(p)
        tt = p.training_terms(obs, a, delay=torch.tensor([0, 2, 3]))
        residual(tt.pred, tt.target, tt.norm).mean().backward()
    zero = [n for n, q in p.named_parameters() if q.grad is None or not q.grad.abs().sum() > 0]
    assert not zero, f"parameters with a zero gradient: {zero}"


@pytest.mark.parametrize("kind", ["flow", "diffusion"])
def test_prefix_input_and_targets(kind):
    p = make(kind).eval()
    obs, a = batch()
    clean = torch.randn(B, P, D)
    delay = torch.tensor([0, 2, 5])
    seen, tt = model_input(p, lambda: p.training_terms(obs, a, clean=clean, delay=delay))
    x, eps = seen[0], tt.noise["eps"]
    if kind == "flow":
        t = tt.noise["t"][:, None, None]
        interp = (1 - t) * eps + t * clean
        assert torch.allclose(tt.target, a - eps)  # target from actions, not from clean
    else:
        ab = p.alphas_cumprod[tt.noise["k"]][:, None, None]
        interp = ab.sqrt() * clean + (1 - ab).sqrt() * eps
        assert torch.equal(tt.target, eps)
    for i, d in enumerate(delay.tolist()):
        assert torch.equal(x[i, :d], clean[i, :d])
        assert torch.allclose(x[i, d:], interp[i, d:])
    seen, _ = model_input(p, lambda: p.training_terms(obs, a, clean=clean, delay=delay, prefix_input="noisy",
                                                      noise=tt.noise))
    assert torch.allclose(seen[0], interp)
    with pytest.raises(ValueError):
        p.training_terms(obs, a, delay=delay, prefix_input="bogus")


def test_act_clean_feeds_the_encoder_and_target_is_actions():
    p = make("act").eval()
    obs, a = batch()
    tt = p.training_terms(obs, a)
    other = p.training_terms(obs, a, clean=torch.randn(B, P, D), noise=tt.noise)
    assert torch.equal(other.target, a)
    assert not torch.equal(other.pred, tt.pred)  # the posterior saw a different chunk
    same_clean = p.training_terms(obs, torch.randn(B, P, D), clean=a, noise=tt.noise)
    assert torch.equal(same_clean.pred, tt.pred)  # actions only enter the target


def test_diffusion_schedule():
    p = make("diffusion")
    ab = p.alphas_cumprod
    assert ab.shape == (100,) and (ab[1:] < ab[:-1]).all() and 0.99 < ab[0] < 1 and ab[-1] < 1e-3
    assert p._timesteps(10) == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    assert "alphas_cumprod" not in p.state_dict()


# ---------------------------------------------------------------- predict_chunk

@pytest.mark.parametrize("kind", KINDS)
def test_hold_keeps_prefix_exactly(kind):
    p = make(kind).eval()
    obs, _ = batch()
    prefix = torch.randn(B, P, D)
    with torch.no_grad():
        for init in ("prefix", "noise"):
            out = p.predict_chunk(obs, prefix, 3, method="hold", init=init, generator=torch.Generator().manual_seed(0))
            assert out.shape == (B, P, D) and torch.isfinite(out).all()
            assert torch.equal(out[:, :3], prefix[:, :3])
            assert not torch.equal(out[:, 3:], prefix[:, 3:])
        delays = torch.tensor([0, 3, 5])
        out = p.predict_chunk(obs, prefix, delays, method="hold", generator=torch.Generator().manual_seed(0))
        for i, d in enumerate(delays.tolist()):
            assert torch.equal(out[i, :d], prefix[i, :d])
            assert not torch.equal(out[i, d:d + 1], prefix[i, d:d + 1])


def test_act_hold_is_the_plain_chunk_with_prefix_rows():
    p = make("act").eval()
    obs, _ = batch()
    prefix = torch.randn(B, P, D)
    with torch.no_grad():
        plain = p.predict_chunk(obs)
        held = p.predict_chunk(obs, prefix, 3)
        assert torch.equal(plain, p.predict_chunk(obs, prefix, 3, method="none"))
    assert torch.equal(held[:, 3:], plain[:, 3:]) and torch.equal(held[:, :3], prefix[:, :3])


@pytest.mark.parametrize("kind", ["flow", "diffusion"])
def test_sampling_is_reproducible_and_batched(kind):
    p = make(kind).eval()
    obs, _ = batch()
    calls = []
    h = p.net.register_forward_hook(lambda m, i, o: calls.append(o.shape[0]))
    with torch.no_grad():
        a1 = p.predict_chunk(obs, num_steps=5, generator=torch.Generator().manual_seed(7))
        a2 = p.predict_chunk(obs, num_steps=5, generator=torch.Generator().manual_seed(7))
        a3 = p.predict_chunk(obs, num_steps=5, generator=torch.Generator().manual_seed(8))
    h.remove()
    assert torch.equal(a1, a2) and not torch.equal(a1, a3)
    assert calls == [B] * 15  # one whole-batch network call per step


@pytest.mark.parametrize("kind", ["flow", "diffusion"])
def test_rtc(kind):
    p = make(kind).eval()
    obs, _ = batch()
    prefix = torch.randn(B, P, D)
    w = torch.tensor([1.0, 1.0, 1.0, 0.6, 0.3, 0.0, 0.0, 0.0])
    gen = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    with torch.no_grad():  # rtc must enable grad itself
        guided = p.predict_chunk(obs, prefix, 3, method="rtc", rtc_weights=w, generator=gen())
        unguided = p.predict_chunk(obs, prefix, 3, method="rtc", rtc_weights=w, rtc_beta=0.0, generator=gen())
        plain = p.predict_chunk(obs, prefix, 3, method="none", generator=gen())
    assert guided.shape == (B, P, D) and torch.isfinite(guided).all()
    assert not guided.requires_grad
    assert torch.allclose(unguided, plain, atol=1e-5)  # beta = 0 is plain sampling
    d_guided = (guided[:, :3] - prefix[:, :3]).norm()
    d_plain = (plain[:, :3] - prefix[:, :3]).norm()
    assert d_guided < 0.5 * d_plain  # pulled toward the prefix where W = 1
    with pytest.raises(ValueError):
        p.predict_chunk(obs, prefix, 3, method="rtc")  # no weights


def test_act_rejects_rtc():
    p = make("act").eval()
    obs, _ = batch()
    with pytest.raises(NotImplementedError):
        p.predict_chunk(obs, torch.zeros(B, P, D), 2, method="rtc", rtc_weights=torch.ones(P))


def test_bad_arguments():
    p = make("flow").eval()
    obs, _ = batch()
    with pytest.raises(ValueError):
        p.predict_chunk(obs, torch.zeros(B, P, D), 2, init="zeros")
    with pytest.raises(ValueError):
        p.predict_chunk(obs, torch.zeros(B, P + 1, D), 2)
    with pytest.raises(NotImplementedError):
        p.predict_chunk(obs, torch.zeros(B, P, D), 2, method="bogus")


# ---------------------------------------------------------------- images

@pytest.mark.parametrize("kind", KINDS)
def test_image_observations(kind):
    sm = ShapeMeta(state_dim=S, action_dim=D, cameras=("top", "wrist"), image_size=(24, 32))
    p = make(kind, sm, image_channels=(8, 16), image_grid=(2, 2)).eval()
    perturb_zero_init(p)  # obs tokens reach the actions only through the gated blocks
    obs, a = batch()
    obs["images"] = torch.rand(B, 2, 3, 24, 32)
    tt = p.training_terms(obs, a)
    assert tt.pred.shape == (B, P, D)
    other = dict(obs, images=torch.rand(B, 2, 3, 24, 32))
    with torch.no_grad():
        g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
        assert not torch.equal(p.predict_chunk(obs, generator=g()), p.predict_chunk(other, generator=g()))
    with pytest.raises(ValueError):
        p.predict_chunk({"state": obs["state"]})


# ---------------------------------------------------------------- checkpoints, registry, LoRA

@pytest.mark.parametrize("kind", KINDS)
def test_save_load_round_trip(kind, tmp_path):
    p = make(kind, dropout=0.1).eval()
    with torch.no_grad():  # make the zero-initialised layers matter
        for q in p.parameters():
            q.add_(torch.randn_like(q) * 0.05)
    stats = {k: torch.rand(S if k.startswith("state") else D) + 0.5 for k in KEYS}
    save_policy(tmp_path / "ckpt", p, stats)
    q, stats2, cfg = load_policy(tmp_path / "ckpt")
    assert type(q) is type(p) and cfg["policy_type"] == kind and q.config == p.config
    assert not q.training
    assert all(torch.equal(stats[k], stats2[k]) for k in KEYS)
    obs, _ = batch()
    prefix = torch.randn(B, P, D)
    with torch.no_grad():
        for method in ("none", "hold"):
            a = p.predict_chunk(obs, prefix, 2, method=method, generator=torch.Generator().manual_seed(5))
            b = q.predict_chunk(obs, prefix, 2, method=method, generator=torch.Generator().manual_seed(5))
            assert torch.equal(a, b)


def test_registry():
    assert policy_class("flow") is FlowPolicy and policy_class("diffusion") is DiffusionPolicy
    assert policy_class("act") is ACTPolicy
    p = build_policy("act", {"chunk_size": 20, "dim": 32}, SM)
    assert isinstance(p, ACTPolicy) and p.config.kl_weight == 10.0 and p.config.latent_dim == 32
    assert FlowConfig().chunk_size == 16 and FlowConfig().num_steps == 10 and FlowConfig().dropout == 0.0
    assert ACTConfig().chunk_size == 20 and ACTConfig().dropout == 0.1
    assert DiffusionConfig().num_train_timesteps == 100
    assert FlowConfig.from_dict(FlowConfig(image_grid=(2, 3)).to_dict()) == FlowConfig(image_grid=(2, 3))
    assert ACTPolicy.stochastic is False and "rtc" not in ACTPolicy.supported_methods
    assert "rtc" in FlowPolicy.supported_methods and "rtc" in DiffusionPolicy.supported_methods


@pytest.mark.parametrize("kind", KINDS)
def test_default_lora_targets(kind):
    p = make(kind)
    targets = p.default_lora_targets()
    modules = dict(p.named_modules())
    assert targets and all(isinstance(modules[t], nn.Linear) for t in targets)
    linears = {n for n, m in modules.items() if isinstance(m, nn.Linear)}
    if kind == "act":
        assert all(t.startswith("decoder.") or t == "action_head" for t in targets)
        assert "action_head" in targets
        assert set(targets) == {n for n in linears if n.startswith("decoder.")} | {"action_head"}
    else:
        assert not any("time_embed" in t or "adaLN_modulation" in t for t in targets)
        excluded = linears - set(targets)
        assert excluded and all("time_embed" in n or "adaLN_modulation" in n for n in excluded)
        assert any(t.endswith("q_proj") for t in targets) and "net.head" in targets


@pytest.mark.parametrize("kind", KINDS)
def test_peft_lora_on_default_targets(kind):
    peft = pytest.importorskip("peft")
    p = make(kind).train()
    targets = p.default_lora_targets()
    model = peft.get_peft_model(p, peft.LoraConfig(r=4, lora_alpha=8, target_modules=targets))
    inner = model.get_base_model()
    obs, a = batch()
    tt = inner.training_terms(obs, a, delay=torch.tensor([1, 2, 3]))
    residual(tt.pred, tt.target, tt.norm).mean().backward()
    trainable = [(n, q) for n, q in model.named_parameters() if q.requires_grad]
    assert trainable and all("lora_" in n for n, _ in trainable)
    assert all(q.grad is not None for _, q in trainable)
    n_adapted = sum(1 for n, _ in model.named_modules() if n.endswith("lora_A"))
    assert n_adapted == len(targets)


# ---------------------------------------------------------------- learning

def test_flow_overfits_a_fixed_batch():
    torch.manual_seed(0)
    p = FlowPolicy(FlowConfig(chunk_size=P, dim=32, num_heads=4, num_layers=1), SM)
    obs, a = batch(4, seed=2)
    noise = {"eps": torch.randn(4, P, D), "t": torch.rand(4)}
    opt = torch.optim.Adam(p.parameters(), lr=3e-3)
    losses = []
    for _ in range(150):  # same x every step: a pure regression that must be memorised
        tt = p.training_terms(obs, a, noise=noise)
        loss = residual(tt.pred, tt.target, tt.norm).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 100, (losses[0], losses[-1])


def test_flow_learns_the_data_with_fresh_noise():
    torch.manual_seed(0)
    p = FlowPolicy(FlowConfig(chunk_size=P, dim=32, num_heads=4, num_layers=1), SM)
    obs, a = batch(4, seed=2)

    def sample_error():
        with torch.no_grad():
            s = p.predict_chunk(obs, generator=torch.Generator().manual_seed(0))
        return (s - a).pow(2).sum(-1).mean().item()

    err0 = sample_error()
    opt = torch.optim.Adam(p.parameters(), lr=1e-2)
    losses = []
    for _ in range(150):
        tt = p.training_terms(obs, a)
        loss = residual(tt.pred, tt.target, tt.norm).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-10:]) < 0.5 * sum(losses[:10])
    assert sample_error() < 0.4 * err0
