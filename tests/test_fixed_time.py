"""The two-time form of per-token time (``FixedTime``) computes what the general form does.

The samplers and training use it for prefix_time="clean" (held / clean rows at the clean
time, every other token at the chunk's time); the general ``token_t`` path is the
reference. Tiny policies, CPU, seconds.
"""

from __future__ import annotations

import pytest
import torch
from torch import nn

from remac_ft.policies import DiffusionConfig, DiffusionPolicy, FlowConfig, FlowPolicy, ShapeMeta

S, D, P, B = 35, 14, 8, 4
SM = ShapeMeta(state_dim=S, action_dim=D)
KINDS = ["flow", "diffusion"]
CLEAN = {"flow": 1.0, "diffusion": 0.0}
TOL = 1e-6


def make(kind: str, **kw):
    torch.manual_seed(0)
    cls, cc = (FlowPolicy, FlowConfig) if kind == "flow" else (DiffusionPolicy, DiffusionConfig)
    p = cls(cc(chunk_size=P, dim=32, num_heads=4, num_layers=2, num_steps=3, prefix_time="clean", **kw), SM)
    with torch.no_grad():  # a trained-looking modulation: time then changes every output
        for n, m in p.named_modules():
            if "adaLN_modulation" in n and isinstance(m, nn.Linear):
                m.weight.normal_(0, 0.1)
                m.bias.normal_(0, 0.1)
    return p.eval()


def general_path(policy):
    """Make every backbone call take the general per-token path (``token_t``) instead of
    the two-time form; returns the list of the per-token times it saw."""
    seen = []
    orig = policy.net.forward

    def fwd(x, obs_tokens, t, token_mask=None, token_t=None, fixed=None):
        if fixed is not None:
            token_t = fixed.token_times(t)
            seen.append(token_t)
        return orig(x, obs_tokens, t, token_mask, token_t)

    policy.net.forward = fwd
    return seen


def assert_rows_close(a: torch.Tensor, b: torch.Tensor):
    diff = (a - b).abs().amax(-1)  # (B, P): the largest difference of each row
    bad = (diff > TOL).nonzero().tolist()
    assert not bad, f"rows (b, i) differ by more than {TOL}: {bad[:5]}, max {diff.max().item():.2e}"


def rows_of(d: torch.Tensor) -> torch.Tensor:
    return torch.arange(P)[None] < d[:, None]


@pytest.mark.parametrize("kind", KINDS)
def test_backbone_two_time_form_equals_general_form_row_by_row(kind):
    p = make(kind, mask_embedding=True)
    net = p.net
    g = torch.Generator().manual_seed(1)
    x, t = torch.randn(B, P, D, generator=g), torch.rand(B, generator=g)
    d = torch.tensor([0, 1, 3, P])  # no clean row, some, all
    with torch.no_grad():
        tokens = net.obs_encoder({"state": torch.randn(B, S, generator=g)})
        tm = (~rows_of(d)).float()
        ft = net.fixed_time(CLEAN[kind], rows_of(d), tokens.shape[1])
        assert ft.step_time is None and ft.token_times(t)[2].tolist() == [CLEAN[kind]] * 3 + [t[2].item()] * (P - 3)
        assert_rows_close(net(x, tokens, t, tm, fixed=ft), net(x, tokens, t, tm, ft.token_times(t)))
        # a sampler's steps: one time for every sequence, its modulation precomputed too
        steps = [0.0, 0.25, 0.7]
        fts = net.fixed_time_steps(CLEAN[kind], rows_of(d), tokens.shape[1], steps)
        assert [f.step_time for f in fts] == steps
        for f, s in zip(fts, steps):
            ts = torch.full((B,), s)
            fast = net(x, tokens, ts, tm, fixed=f)
            assert_rows_close(fast, net(x, tokens, ts, tm, f.token_times(ts)))
            assert_rows_close(fast, net(x, tokens, ts, tm, fixed=net.fixed_time(CLEAN[kind], rows_of(d), tokens.shape[1])))
        # the per-token times are really read: the clean rows change the output
        assert (net(x, tokens, t, tm, fixed=ft) - net(x, tokens, t, tm)).abs().max().item() > 1e-3
    with pytest.raises(ValueError, match="not both"):
        net(x, tokens, t, tm, ft.token_times(t), fixed=ft)
    with pytest.raises(ValueError, match="made for"):
        net(x, tokens[:, :1], t, tm, fixed=ft)


@pytest.mark.parametrize("kind", KINDS)
def test_training_two_time_form_equals_general_form_with_gradients(kind):
    fast, ref = make(kind).train(), make(kind).train()
    seen = general_path(ref)
    g = torch.Generator().manual_seed(2)
    obs, actions = {"state": torch.randn(B, S, generator=g)}, torch.randn(B, P, D, generator=g)
    d = torch.tensor([0, 1, 3, 5])
    a = fast.training_terms(obs, actions, delay=d, prefix_input="clean")
    b = ref.training_terms(obs, actions, delay=d, prefix_input="clean", noise=a.noise)
    assert len(seen) == 1  # the reference really took the general path
    assert_rows_close(a.pred, b.pred)
    (a.pred ** 2).sum().backward()
    (b.pred ** 2).sum().backward()
    for (name, pa), pb in zip(fast.named_parameters(), ref.parameters()):
        if pa.grad is not None:
            assert torch.allclose(pa.grad, pb.grad, atol=1e-5, rtol=1e-5), name
    assert fast.net.blocks[0].adaLN_modulation.weight.grad.abs().max() > 0  # the clean rows' branch trains too


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("init", ["prefix", "noise"])
def test_sampler_fast_path_equals_general_path_row_by_row(kind, init):
    fast, ref = make(kind), make(kind)
    seen = general_path(ref)
    g = torch.Generator().manual_seed(3)
    obs, prefix = {"state": torch.randn(B, S, generator=g)}, torch.randn(B, P, D, generator=g)
    for d in (torch.tensor([1, 2, 2, 4]), 3):
        a = fast.predict_chunk(obs, prefix, d, init=init, generator=torch.Generator().manual_seed(0))
        b = ref.predict_chunk(obs, prefix, d, init=init, generator=torch.Generator().manual_seed(0))
        assert_rows_close(a, b)
    assert len(seen) == 2 * 3  # every step of both calls took the general path in the reference
    # the two-time form makes each step's time modulation once per chunk, and each step is the
    # sampler's own time
    calls = []
    orig = fast.net.fixed_time_steps
    fast.net.fixed_time_steps = lambda *a: calls.append(a[3]) or orig(*a)
    fast.predict_chunk(obs, prefix, 2, init=init)
    n = fast.config.num_steps
    want = [i / n for i in range(n)] if kind == "flow" else [k / fast.num_train_timesteps for k in fast._timesteps(n)]
    assert calls == [want]
