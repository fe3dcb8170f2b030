"""Per-token time, training-time RTC and the REMAC preset (tiny policies, CPU, seconds)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from omegaconf import OmegaConf
from torch import nn

from remac_ft.checkpoint import load_policy, save_policy
from remac_ft.config.loader import SCHEMA_KEYS, ConfigError, load_config, resolved_dict
from remac_ft.config.presets import PRESETS
from remac_ft.config.schema import RecipeConfig, RemacConfig
from remac_ft.policies import ACTConfig, ACTPolicy, DiffusionConfig, DiffusionPolicy, FlowConfig, FlowPolicy, ShapeMeta
from remac_ft.policies.base import residual
from remac_ft.policies.layers import modulate
from remac_ft.remac.module import RemacModule
from remac_ft.remac.ttrtc import ttrtc_delays, ttrtc_loss

ROOT = Path(__file__).resolve().parents[1]
S, D, P, B = 35, 14, 8, 4
SM = ShapeMeta(state_dim=S, action_dim=D)
KINDS = ["flow", "diffusion"]
CLEAN = {"flow": 1.0, "diffusion": 0.0}


def make(kind: str, **kw):
    torch.manual_seed(0)
    cls, cc = (FlowPolicy, FlowConfig) if kind == "flow" else (DiffusionPolicy, DiffusionConfig)
    p = cls(cc(chunk_size=P, dim=32, num_heads=4, num_layers=2, num_steps=3, **kw), SM)
    with torch.no_grad():  # a trained-looking modulation: time then changes every output
        for n, m in p.named_modules():
            if "adaLN_modulation" in n and isinstance(m, nn.Linear):
                m.weight.normal_(0, 0.1)
                m.bias.normal_(0, 0.1)
    return p.eval()


def batch(b=B, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(b, S, generator=g), "actions": torch.randn(b, P, D, generator=g),
            "is_pad": torch.zeros(b, P, dtype=torch.bool), "index": torch.arange(b)}


def stats():
    return {"state_mean": torch.zeros(S), "state_std": torch.ones(S),
            "action_mean": torch.zeros(D), "action_std": torch.ones(D)}


def capture_times(policy):
    """Record (t, per-token times or None) of every backbone call (the general form's
    ``token_t``, or the times a two-time ``fixed`` stands for)."""
    seen = []
    orig = policy.net.forward

    def fwd(x, obs_tokens, t, token_mask=None, token_t=None, fixed=None):
        if fixed is not None:
            if fixed.step_time is not None:  # a precomputed step: t must be its time
                assert torch.all(t == fixed.step_time)
            token_t = fixed.token_times(t)
        seen.append((t.detach().clone(), None if token_t is None else token_t.detach().clone()))
        return orig(x, obs_tokens, t, token_mask, fixed=fixed) if fixed is not None else orig(x, obs_tokens, t, token_mask, token_t)

    policy.net.forward = fwd
    return seen


def reference_per_token(net, x, obs_tokens, times):
    """The backbone written out token by token: time embedding and adaLN per token, no sharing."""
    p = x.shape[1]
    h = torch.cat([obs_tokens, net.in_proj(x) + net.pos_embed[:, :p]], dim=1)
    c = torch.stack([net.time_embed(times[:, n]) for n in range(times.shape[1])], dim=1)  # (B, N+P, dim)
    for blk in net.blocks:
        sh1, sc1, g1, sh2, sc2, g2 = blk.adaLN_modulation(F.silu(c)).chunk(6, dim=-1)
        h = h + g1 * blk.attn(blk.norm1(h) * (1 + sc1) + sh1)
        h = h + g2 * blk.mlp(blk.norm2(h) * (1 + sc2) + sh2)
    shift, scale = net.final_adaLN_modulation(F.silu(c[:, -p:])).chunk(2, dim=-1)
    return net.head(modulate(net.final_norm(h[:, -p:]), shift, scale))


# ---------------------------------------------------------------- per-token time

@pytest.mark.parametrize("kind", KINDS)
def test_equal_times_compute_what_a_checkpoint_computes_today(kind, tmp_path):
    p = make(kind)
    # a checkpoint written before per-token time existed: its config has no prefix_time
    save_policy(tmp_path / "ck", p, stats())
    cfg = json.loads((tmp_path / "ck" / "config.json").read_text())
    del cfg["policy"]["prefix_time"]
    (tmp_path / "ck" / "config.json").write_text(json.dumps(cfg))
    loaded, _, _ = load_policy(tmp_path / "ck")  # strict: no new parameters
    assert loaded.config.prefix_time == "chunk"
    g = torch.Generator().manual_seed(3)
    x, t = torch.randn(B, P, D, generator=g), torch.rand(B, generator=g)
    obs = {"state": torch.randn(B, S, generator=g)}
    with torch.no_grad():
        tokens = loaded.net.obs_encoder(obs)
        today = loaded.net(x, tokens, t)
        equal = loaded.net(x, tokens, t, token_t=t[:, None].expand(B, P).clone())
        ref = reference_per_token(loaded.net, x, tokens, t[:, None].expand(B, P + tokens.shape[1]))
        assert torch.equal(today, p.net(x, p.net.obs_encoder(obs), t))
    assert (equal - today).abs().max().item() <= 1e-6
    assert (ref - today).abs().max().item() <= 1e-6
    # a held prefix with prefix_time="chunk" samples exactly as before
    prefix = torch.randn(B, P, D, generator=g)
    a = loaded.predict_chunk(obs, prefix, 2, generator=torch.Generator().manual_seed(0))
    b = p.predict_chunk(obs, prefix, 2, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)


@pytest.mark.parametrize("kind", KINDS)
def test_per_token_times_match_the_token_by_token_reference(kind):
    p = make(kind)
    g = torch.Generator().manual_seed(4)
    x, t = torch.randn(B, P, D, generator=g), torch.rand(B, generator=g)
    tt = torch.rand(B, P, generator=g)
    tt[:, :3] = 1.0  # shared values, as a sampling step has, and distinct ones
    with torch.no_grad():
        tokens = p.net.obs_encoder({"state": torch.randn(B, S, generator=g)})
        out = p.net(x, tokens, t, token_t=tt)
        ref = reference_per_token(p.net, x, tokens, torch.cat([t[:, None].expand(B, tokens.shape[1]), tt], 1))
        chunk = p.net(x, tokens, t)
    assert (out - ref).abs().max().item() <= 1e-5
    assert (out - chunk).abs().max().item() > 1e-3  # the per-token times are really read
    with pytest.raises(ValueError, match="token_t must be"):
        p.net(x, tokens, t, token_t=tt[:, :2])


@pytest.mark.parametrize("kind", KINDS)
def test_training_puts_clean_time_on_prefix_rows_row_by_row(kind):
    p = make(kind, prefix_time="clean")
    seen = capture_times(p)
    d = torch.tensor([0, 1, 3, 5])
    bt = batch()
    p.training_terms({"state": bt["state"]}, bt["actions"], delay=d, prefix_input="clean")
    t, tt = seen[-1]
    for b in range(B):
        for i in range(P):
            want = CLEAN[kind] if i < d[b] else t[b].item()
            assert tt[b, i].item() == pytest.approx(want, abs=0), (b, i)
    # noisy prefix input: no row is clean, so every row keeps the chunk's time
    p.training_terms({"state": bt["state"]}, bt["actions"], delay=d, prefix_input="noisy")
    assert seen[-1][1] is None
    # the default policy keeps one time per chunk
    q = make(kind)
    seen_q = capture_times(q)
    q.training_terms({"state": bt["state"]}, bt["actions"], delay=d, prefix_input="clean")
    assert seen_q[-1][1] is None


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("init", ["prefix", "noise"])
def test_sampling_holds_prefix_rows_at_clean_time_row_by_row(kind, init):
    p = make(kind, prefix_time="clean")
    seen = capture_times(p)
    bt = batch()
    prefix = torch.randn(B, P, D)
    d = torch.tensor([1, 2, 2, 4])
    out = p.predict_chunk({"state": bt["state"]}, prefix, d, init=init, generator=torch.Generator().manual_seed(0))
    assert len(seen) == 3
    for t, tt in seen:
        for b in range(B):
            for i in range(P):
                want = CLEAN[kind] if i < d[b] else t[b].item()
                assert tt[b, i].item() == want, (b, i)
    assert torch.equal(out[0, :1], prefix[0, :1]) and torch.equal(out[3, :4], prefix[3, :4])
    # nothing held (d = 0) or the prefix ignored: one time per chunk
    p.predict_chunk({"state": bt["state"]}, prefix, 0)
    p.predict_chunk({"state": bt["state"]}, prefix, 2, method="none")
    assert all(tt is None for _, tt in seen[3:])


def test_act_refuses_per_token_time():
    act = ACTPolicy(ACTConfig(chunk_size=P, dim=32, num_heads=4, vae_layers=1, encoder_layers=1,
                              decoder_layers=1), SM)
    with pytest.raises(NotImplementedError, match="per-token time"):
        RemacModule(act, OmegaConf.structured(RemacConfig(method="ttrtc")))
    with pytest.raises(ValueError, match="prefix_time"):
        make("flow", prefix_time="fresh")


# ---------------------------------------------------------------- training-time RTC

def test_ttrtc_delays_cover_the_whole_interval_from_the_start():
    d = ttrtc_delays(4000, 0, 4)
    assert set(d.tolist()) == {0, 1, 2, 3, 4}
    assert (d.bincount().float() / 4000 - 0.2).abs().max() < 0.04


@pytest.mark.parametrize("kind", KINDS)
def test_ttrtc_loss_covers_rows_at_or_after_d_only(kind):
    p = make(kind, prefix_time="clean").train()
    bt = batch()
    bt["is_pad"][1, -2:] = True
    d = torch.tensor([0, 2, 3, 7])
    out = []

    def keep(module, inputs, output):
        output.retain_grad()
        out.append(output)

    h = p.net.register_forward_hook(keep)
    torch.manual_seed(5)
    loss, logs = ttrtc_loss(p, bt, 0, 4, weight=1.0, delays=d)
    h.remove()
    loss.backward()
    grad = out[0].grad.abs().sum(-1)  # (B, P): d loss / d prediction, per row
    for b in range(B):
        for i in range(P):
            trained = i >= d[b] and not bt["is_pad"][b, i]
            assert (grad[b, i] > 0) == trained, (b, i)
    # the value: the masked mean of the per-row residuals over rows >= d
    torch.manual_seed(5)
    terms = p.training_terms({"state": bt["state"]}, bt["actions"], delay=d, prefix_input="clean")
    r = residual(terms.pred, terms.target, terms.norm)
    m = (torch.arange(P)[None] >= d[:, None]) & ~bt["is_pad"]
    want = torch.stack([r[b][m[b]].mean() for b in range(B)]).mean()
    assert loss.item() == pytest.approx(want.item(), rel=1e-6)
    assert logs["d_mean"].item() == pytest.approx(3.0)


def test_ttrtc_loss_needs_per_token_time():
    with pytest.raises(ValueError, match="per-token time"):
        ttrtc_loss(make("flow"), batch(), 0, 4)


def test_ttrtc_module_trains_lora_without_base_samples_or_delta():
    p = make("flow")
    cfg = OmegaConf.structured(RemacConfig(method="ttrtc", q_max=3))
    cfg.train.optim.warmup_steps = 0
    m = RemacModule(p, cfg, num_steps=3, dataset_size=B)
    assert m.policy.config.prefix_time == "clean" and m.cache is None
    calls = []
    m.base_samples = lambda *a, **k: calls.append(a)  # the curriculum would call it
    seen = capture_times(m.policy)
    opt = m.configure_optimizers()["optimizer"]
    before = {k: v.clone() for k, v in m.lora_state().items()}
    for i in range(2):
        loss, logs = m.compute_losses(batch(seed=i))
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert not calls and set(logs) == {"L_m", "d_mean"}  # no sigma, no L_delta
    assert len(seen) == 2  # one forward per step: no frozen-base pass for a Delta term
    assert any(not torch.equal(before[k], v) for k, v in m.lora_state().items())


def test_remac_with_prefix_time_clean_trains_prefix_rows_at_clean_time():
    p = make("flow")
    cfg = OmegaConf.structured(RemacConfig(prefix_time="clean", anneal_delays=False, q_max=3,
                                           self_cond_rows="prefix", mask_embedding=True))
    m = RemacModule(p, cfg, num_steps=2, dataset_size=B)
    seen = capture_times(m.policy)
    m.compute_losses(batch())
    mixed = [s for s in seen if s[1] is not None]
    assert mixed, "no per-token times in the REMAC step"
    for t, tt in mixed:
        d = (tt == 1.0).sum(1)
        for b in range(B):
            assert torch.all(tt[b, :d[b]] == 1.0) and torch.all(tt[b, d[b]:] == t[b])


# ---------------------------------------------------------------- preset

def test_presets_resolve_to_documented_keys():
    defaults = OmegaConf.structured(RecipeConfig)
    design = (ROOT / "docs" / "design.md").read_text()
    assert set(PRESETS["paper"]) == set(PRESETS["best"])
    for key, value in PRESETS["paper"].items():
        assert key in SCHEMA_KEYS and OmegaConf.select(defaults, key) == value  # paper = the defaults
        assert f"`{key}" in design, f"{key} is not documented in docs/design.md"
    best = load_config(["recipe=flow_transfer_cube", "remac.preset=best"], command="fit")
    for key, value in PRESETS["best"].items():
        assert OmegaConf.select(best, key) == value
    paper = load_config(["recipe=flow_transfer_cube", "remac.preset=paper"], command="fit")
    assert resolved_dict(paper) == resolved_dict(load_config(["recipe=flow_transfer_cube"], command="fit"))
    assert any(OmegaConf.select(paper, k) != v for k, v in PRESETS["best"].items())


def test_preset_leaves_explicit_keys_and_resolves_once(tmp_path):
    cfg = load_config(["recipe=flow_transfer_cube", "remac.preset=best", "remac.anneal_delays=false"], command="fit")
    assert cfg.remac.anneal_delays is False and cfg.remac.self_cond_rows == "prefix"
    # the saved resolved recipe reads back to the same configuration
    f = tmp_path / "r.yaml"
    f.write_text(OmegaConf.to_yaml(cfg))
    again = load_config([f"recipe={f}"], command="fit")
    assert resolved_dict(again) == resolved_dict(cfg)
    # ACT has no time: best leaves prefix_time at chunk, and asking for it is a config error
    act = load_config(["recipe=act_transfer_cube", "remac.preset=best"], command="fit")
    assert act.remac.prefix_time == "chunk" and act.remac.self_cond_rows == "prefix"
    with pytest.raises(ConfigError, match="per-token time"):
        load_config(["recipe=act_transfer_cube", "remac.method=ttrtc"], command="fit")
    with pytest.raises(ConfigError, match="remac.preset must be one of paper, best"):
        load_config(["recipe=flow_transfer_cube", "remac.preset=fastest"], command="fit")


def test_best_on_diffusion_is_its_own_validation_choice():
    """Diffusion's `best` (chosen by its own validation stage) turns REMAC's training terms off and
    keeps the chunk's time for the held rows: the keys of the comparison's lora finetune."""
    diff = load_config(["recipe=diffusion_transfer_cube_dyn"], command="fit")  # the recipe says preset: best
    assert diff.remac.preset == "best"
    assert (diff.remac.prefix_mask, diff.remac.curriculum, diff.remac.delta_loss) == (False, False, False)
    assert diff.remac.prefix_time == "chunk" and diff.sampling.init == "noise"
    flow = load_config(["recipe=flow_transfer_cube_dyn"], command="fit")
    assert (flow.remac.prefix_mask, flow.remac.curriculum, flow.remac.delta_loss) == (True, True, True)
    assert flow.remac.prefix_time == "clean"
    # explicit keys still win over the policy's preset
    on = load_config(["recipe=diffusion_transfer_cube_dyn", "remac.prefix_mask=true"], command="fit")
    assert on.remac.prefix_mask is True and on.remac.curriculum is False
    # the measured finetune: the comparison's lora keys train what the preset trains
    from remac_ft.studies.spec import load as load_study

    mc = load_study("method_comparison")  # studies/method_comparison.yaml
    lora = load_config(["recipe=diffusion_transfer_cube_dyn", *mc.setups["diffusion"].overrides, *mc.finetunes["lora"]],
                       command="fit")
    trained = ("prefix_mask", "curriculum", "delta_loss", "prefix_time", "method", "lora_rank", "lora_alpha",
               "q_min", "q_max", "lambda_m", "prefix_input", "mask_embedding")
    assert {k: lora.remac[k] for k in trained} == {k: diff.remac[k] for k in trained}
    assert lora.remac.train == diff.remac.train


def test_ttrtc_saved_recipe_says_clean_time(tmp_path):
    """ttrtc always uses the clean time for the held rows; the saved recipe says so."""
    from remac_ft.config.loader import save_resolved

    cfg = load_config(["recipe=flow_transfer_cube", "remac.method=ttrtc"], command="fit")
    assert cfg.remac.prefix_time == "clean"
    saved = save_resolved(cfg, tmp_path / "remac")
    assert "prefix_time: clean" in saved.read_text() and "prefix_time: chunk" not in saved.read_text()
    # an older ttrtc run's recipe.yaml (prefix_time: chunk) still loads, resolved to clean
    old = tmp_path / "old" / "recipe.yaml"
    old.parent.mkdir()
    old.write_text(saved.read_text().replace("prefix_time: clean", "prefix_time: chunk"))
    assert load_config([f"ckpt={old.parent}"], command="eval").remac.prefix_time == "clean"
    with pytest.raises(ConfigError, match="drop remac.prefix_time=chunk"):
        load_config(["recipe=flow_transfer_cube", "remac.method=ttrtc", "remac.prefix_time=chunk"], command="fit")
    assert load_config(["recipe=flow_transfer_cube"], command="fit").remac.prefix_time == "chunk"  # remac: as before


def test_ttrtc_harness_method_holds_the_prefix_from_noise():
    from remac_ft.execution.strategies import MissingPolicy, make_strategy, strategy_policy
    from remac_ft.policies.runner import PolicyRunner

    r = PolicyRunner(make("flow", prefix_time="clean"), stats())
    s = make_strategy("ttrtc", ttrtc=r, init="prefix")
    assert strategy_policy("ttrtc") == "ttrtc" and s.method == "hold" and s.init == "noise"
    assert make_strategy("remac", remac=r, init="prefix").init == "prefix"
    with pytest.raises(MissingPolicy, match="training-time RTC"):
        make_strategy("ttrtc", base=r, remac=r)
