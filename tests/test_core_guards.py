"""Guards of REMAC's core that a plausible wrong implementation cannot pass (issue 33).

Each test here fails under one deliberately broken version of the product
(``benchmarks/core_breaks.py``; ``benchmarks/check_breaks.py`` runs them all):
prefix-held sampling (eq. 7) conditions the generated rows on the prefix, annealing
reaches the module's q and sigma draws, the A~ cache is keyed by dataset index, the
frozen base of the Delta term runs with the adapter off on the same input x, and BID
measures coherence in normalized units.
"""

from __future__ import annotations

import copy

import lightning as L
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torch import nn

from remac_ft.config.schema import RemacConfig
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import identity_stats
from remac_ft.policies import DiffusionConfig, DiffusionPolicy, FlowConfig, FlowPolicy, ShapeMeta
from remac_ft.policies.base import ChunkPolicy, PolicyConfig
from remac_ft.policies.runner import PolicyRunner
from remac_ft.remac.module import RemacModule
from remac_ft.remac.schedules import delay_interval, sigma_at

S, D, P, B = 5, 3, 8, 6
SM = ShapeMeta(state_dim=S, action_dim=D)


def open_gates(policy: nn.Module) -> nn.Module:
    """adaLN-Zero starts every block as the identity (rows would not see each other)."""
    with torch.no_grad():
        for name, mod in policy.named_modules():
            if "adaLN_modulation" in name and isinstance(mod, nn.Linear):
                mod.weight.normal_(0, 0.2)
                mod.bias.normal_(0, 0.2)
    return policy


def denoiser(kind: str, **kw):
    torch.manual_seed(0)
    cfg = dict(chunk_size=P, dim=32, num_heads=4, num_layers=1, num_steps=4, **kw)
    pol = FlowPolicy(FlowConfig(**cfg), SM) if kind == "flow" else DiffusionPolicy(DiffusionConfig(**cfg), SM)
    return open_gates(pol).eval()


def rcfg(**kw):
    c = OmegaConf.structured(RemacConfig)
    c.train.optim.warmup_steps = 0
    for k, v in kw.items():
        OmegaConf.update(c, k, v)
    return c


def batch_for(index, seed=0):
    """A batch whose example i is always the same observation and chunk (a dataset)."""
    index = torch.as_tensor(index)
    g = torch.Generator().manual_seed(seed)
    states, acts = torch.randn(64, S, generator=g), torch.randn(64, P, D, generator=g)
    return {"state": states[index], "actions": acts[index], "is_pad": torch.zeros(len(index), P, dtype=torch.bool),
            "index": index}


# ---------------------------------------------------------------- eq. 7: prefix-held sampling

@pytest.mark.parametrize("kind", ["flow", "diffusion"])
@pytest.mark.parametrize("init", ["prefix", "noise"])
def test_held_prefix_conditions_the_generated_rows(kind, init):
    """Rows >= d come out of a sampler that saw the held rows: they change with the prefix
    and differ from the unconditioned sample from the same noise (pasting the prefix into
    a plain sample would pass an 'rows < d equal the prefix' check, not this one)."""
    pol, d = denoiser(kind), 3
    obs = {"state": torch.randn(2, S)}
    prefix = torch.randn(2, P, D)
    other = prefix.clone()
    other[:, :d] += 1.0  # differs only in the held rows
    gen = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    with torch.no_grad():
        held = pol.predict_chunk(obs, prefix, d, method="hold", init=init, generator=gen())
        held_other = pol.predict_chunk(obs, other, d, method="hold", init=init, generator=gen())
        plain = pol.predict_chunk(obs, None, 0, method="none", generator=gen())
    assert torch.equal(held[:, :d], prefix[:, :d])
    assert (held[:, d:] - plain[:, d:]).abs().max() > 1e-3
    assert (held[:, d:] - held_other[:, d:]).abs().max() > 1e-3


# ---------------------------------------------------------------- annealing inside the module

class _Batches(torch.utils.data.Dataset):
    def __init__(self, n):
        self.n = n
        g = torch.Generator().manual_seed(0)
        self.state, self.actions = torch.randn(n, S, generator=g), torch.randn(n, P, D, generator=g)

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return {"state": self.state[i], "actions": self.actions[i], "is_pad": torch.zeros(P, dtype=torch.bool),
                "index": torch.tensor(i)}


class _Record(L.Callback):
    def __init__(self):
        self.rows = []

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
        m = trainer.callback_metrics
        self.rows.append((trainer.global_step - 1, float(m["train/q"]), float(m["train/sigma"]),
                          float(m["train/self_cond_frac"])))


def test_annealing_reaches_the_module_draws():
    """A real Trainer past progress 0.5: the logged q follows delay_interval, every drawn
    delay lies in [q, q_max] (and the low ones do appear), sigma follows its schedule and
    self-conditioning appears once sigma < 1."""
    total, q_max, q_min = 10, 6, 0
    pol = denoiser("flow").train()
    cfg = rcfg(q_min=q_min, q_max=q_max, sigma_warmup=0.2, sigma_end=0.6)
    module = RemacModule(pol, cfg, num_steps=2, total_steps=total, dataset_size=32)
    drawn = []
    real = module.policy.training_terms

    def spy(obs, actions, *, delay=None, **kw):
        if torch.is_grad_enabled():  # the adapted pass (the frozen one repeats the same d)
            drawn.append((module.global_step, delay.clone()))
        return real(obs, actions, delay=delay, **kw)

    module.policy.training_terms = spy
    rec = _Record()
    loader = torch.utils.data.DataLoader(_Batches(32), batch_size=16, shuffle=False)
    val = torch.utils.data.DataLoader(_Batches(8), batch_size=8)
    trainer = L.Trainer(max_steps=total, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, callbacks=[rec], accelerator="cpu", val_check_interval=total // 2,
                        check_val_every_n_epoch=None, num_sanity_val_steps=0)
    trainer.fit(module, loader, val)
    assert [r[0] for r in rec.rows] == list(range(total))
    # the metric names the recipes, loggers and the progress bar read
    assert {f"train/{k}" for k in ("loss", "L_m", "L_delta", "q", "sigma", "d_mean", "self_cond_frac")} | {
        "val/loss", "val/L_m"} <= set(trainer.logged_metrics)
    assert {"train/loss", "train/L_m", "train/sigma", "val/loss"} <= set(trainer.progress_bar_metrics)
    assert not {"train/q", "train/d_mean", "val/L_m"} & set(trainer.progress_bar_metrics)
    for step, q, sigma, frac in rec.rows:
        p = step / total
        assert q == delay_interval(p, q_min, q_max)[0], step
        assert sigma == pytest.approx(sigma_at(p, "piecewise_linear", 0.2, 0.6)), step
        if sigma == 1.0:
            assert frac == 0.0
    assert rec.rows[-1][1] < q_max / 2 and rec.rows[-1][2] == 0.0 and rec.rows[-1][3] == 1.0
    for step, d in drawn:
        lo = delay_interval(step / total, q_min, q_max)[0]
        assert int(d.min()) >= lo and int(d.max()) <= q_max, step
    late = torch.cat([d for step, d in drawn if step / total > 0.5])
    assert int(late.min()) < q_max // 2  # the widened interval is actually sampled


# ---------------------------------------------------------------- the A~ cache

def test_cache_is_keyed_by_dataset_index():
    """dataset_size > B and a shuffled index: cache[i] is the base's sample for example i,
    and a later batch that holds example i at another position reads that same A~."""
    pol = denoiser("flow").train()
    module = RemacModule(pol, rcfg(sigma_schedule="constant", sigma_value=0.0), num_steps=2,
                         total_steps=10, dataset_size=40)
    samples, clean_seen = [], []
    real_predict, real_terms = pol.predict_chunk, module.policy.training_terms

    def predict_spy(obs, *a, **k):
        assert k.get("num_steps") == module.num_steps and k.get("method") == "none"  # the module's n, no prefix
        out = real_predict(obs, *a, **k)
        samples.append((obs["state"].clone(), out.clone()))
        return out

    def terms_spy(obs, actions, *, clean=None, **k):
        if torch.is_grad_enabled():
            clean_seen.append(clean.detach().clone())
        return real_terms(obs, actions, clean=clean, **k)

    pol.predict_chunk, module.policy.training_terms = predict_spy, terms_spy
    first = [31, 4, 17, 9, 26, 12]
    b1 = batch_for(first)
    module.compute_losses(b1)
    assert len(samples) == 1
    states, a_tilde = samples[0]
    assert torch.equal(states, b1["state"])  # every sample self-conditions (sigma = 0)
    for row, i in enumerate(first):
        assert bool(module.cached[i]) and torch.equal(module.cache[i], a_tilde[row]), i
    assert int(module.cached.sum()) == len(first)
    # A^mix of the first batch took each example's own A~ (self_cond_rows=all)
    assert torch.equal(clean_seen[0], a_tilde)
    # a reshuffled batch: seen examples at new positions plus two unseen ones
    second = [9, 35, 31, 12, 2, 4]
    b2 = batch_for(second)
    module.compute_losses(b2)
    assert len(samples) == 2 and torch.equal(samples[1][0], b2["state"][[1, 4]])  # only 35 and 2 sampled
    for row, i in enumerate(second):
        assert torch.equal(clean_seen[1][row], module.cache[i]), i
    for row, i in enumerate(first):
        if i in second:
            assert torch.equal(clean_seen[1][second.index(i)], a_tilde[row]), i


# ---------------------------------------------------------------- the frozen base of the Delta term

def test_delta_base_pass_is_the_base_without_adapter_on_the_same_noise():
    """The Delta term's u~ is the frozen base's prediction at the adapted pass's input x:
    same noise and time, adapter off. (L_delta equals L_m whatever u~ is, so the loss
    value cannot tell; the pass itself is checked against a copy of the base.)"""
    pol = denoiser("flow").train()
    reference = copy.deepcopy(pol).eval()
    module = RemacModule(pol, rcfg(sigma_schedule="constant", sigma_value=1.0), num_steps=2,
                         total_steps=10, dataset_size=40)
    with torch.no_grad():  # a trained adapter: B != 0, so adapter-on and adapter-off differ
        for name, p in module.peft.named_parameters():
            if "lora_B" in name:
                p.normal_(0, 0.3)
    calls = []
    real = module.policy.training_terms

    def spy(obs, actions, **kw):
        out = real(obs, actions, **kw)
        calls.append({"obs": obs, "actions": actions, "kw": dict(kw), "out": out, "grad": torch.is_grad_enabled()})
        return out

    module.policy.training_terms = spy
    module.compute_losses(batch_for([3, 1, 4, 15, 9, 2]))
    assert [c["grad"] for c in calls] == [True, False]
    adapted, base = calls
    assert base["out"].noise["eps"] is not None
    assert torch.equal(base["out"].noise["eps"], adapted["out"].noise["eps"])
    assert torch.equal(base["out"].noise["t"], adapted["out"].noise["t"])
    kw = {k: base["kw"][k] for k in ("clean", "delay", "prefix_input")}
    with torch.no_grad():
        expected = reference.training_terms(base["obs"], base["actions"], noise=adapted["out"].noise, **kw).pred
        adapted_ref = reference.training_terms(adapted["obs"], adapted["actions"], noise=adapted["out"].noise,
                                               **{k: adapted["kw"][k] for k in kw}).pred
    assert torch.allclose(base["out"].pred, expected, atol=1e-6)
    assert (adapted["out"].pred.detach() - adapted_ref).abs().max() > 1e-3  # the adapter was on there


# ---------------------------------------------------------------- BID in normalized units

class _Planted(ChunkPolicy):
    """Returns planted candidates (normalized units), the same ones at every call."""

    policy_type = "planted"
    supported_methods = ("none", "hold")

    def __init__(self, cands):
        super().__init__(PolicyConfig(chunk_size=cands.shape[1]), ShapeMeta(1, cands.shape[2]))
        self.cands = cands

    def predict_chunk(self, obs, prefix=None, delay=0, **kw):
        n = len(self.cands)
        return self.cands.repeat(obs["state"].shape[0] // n, 1, 1)


def test_bid_choice_flips_between_raw_and_normalized_units():
    """Joint 1's range is 100x joint 0's. Candidate 0 is off by 0.5 std on joint 1 (50 raw
    units), candidate 1 by 5 std on joint 0 (5 raw units): raw units would keep candidate 1,
    BID keeps candidate 0."""
    p, h = 4, 2
    std = torch.tensor([1.0, 100.0])
    cands = torch.zeros(2, p, 2)
    cands[0, :, 1] = 0.5
    cands[1, :, 0] = 5.0
    r = PolicyRunner(_Planted(cands), {**identity_stats(1, 2), "action_std": std})
    strat = make_strategy("bid", r, bid_samples=2, bid_rho=0.9)
    strat.reset(0)
    prefix = np.zeros((1, p, 2), dtype=np.float32)  # the previous chunk: the action mean
    out = strat.propose({"state": np.zeros((1, 1), np.float32)}, prefix, np.array([1]), h)
    np.testing.assert_allclose(out[0], (cands[0] * std).numpy())
    assert strat.last_costs.argmin(1).tolist() == [0]
    raw = np.linalg.norm((cands * std).numpy()[:, : p - h], axis=-1) @ (0.9 ** np.arange(p - h))
    assert raw.argmin() == 1  # the planted pair does flip with the units
    np.testing.assert_allclose(strat.last_costs[0], [0.5 * 1.9, 5.0 * 1.9], rtol=1e-6)


# ---------------------------------------------------------------- RTC's guidance weight

def test_rtc_guidance_weight_known_values():
    """c(tau) = min(beta, (1 - tau) / (tau r^2)), r^2 = (1 - tau)^2 / (tau^2 + (1 - tau)^2)."""
    c = FlowPolicy._rtc_guidance_weight
    assert c(0.0, 5.0) == 5.0 and c(1.0, 5.0) == 0.0
    assert c(0.5, 5.0) == pytest.approx(2.0)  # r^2 = 1/2
    assert c(0.75, 5.0) == pytest.approx(0.25 / (0.75 * (0.0625 / 0.625)))
    assert c(0.1, 5.0) == 5.0 and c(0.1, 20.0) == pytest.approx(0.9 / (0.1 * 0.81 / 0.82))


def test_flow_rtc_step_is_the_guided_euler_step():
    """Two Euler steps of RTC computed by hand (tau = 0: c = beta; tau = 1/2: c = 2)."""
    pol, beta = denoiser("flow"), 5.0
    obs = {"state": torch.randn(2, S)}
    prefix = torch.randn(2, P, D)
    w = torch.linspace(1.0, 0.0, P)
    out = pol.predict_chunk(obs, prefix, 0, method="rtc", rtc_weights=w, rtc_beta=beta, num_steps=2,
                            generator=torch.Generator().manual_seed(2))
    x = torch.randn((2, P, D), generator=torch.Generator().manual_seed(2))
    tokens = pol.net.obs_encoder(obs).detach()
    for i, c in enumerate([beta, 2.0]):
        tau = i / 2
        xg = x.detach().requires_grad_(True)
        v = pol.net(xg, tokens, torch.full((2,), tau))
        x1 = xg + (1 - tau) * v
        (g,) = torch.autograd.grad(x1, xg, w[None, :, None] * (prefix - x1.detach()))
        x = (xg + (v + c * g) / 2).detach()
    assert torch.allclose(out, x, atol=1e-5)


# ---------------------------------------------------------------- training-time RTC's loss

def test_ttrtc_loss_default_weight_and_seeded_delays():
    from remac_ft.remac.ttrtc import ttrtc_delays, ttrtc_loss

    a = ttrtc_delays(50, 1, 5, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, ttrtc_delays(50, 1, 5, generator=torch.Generator().manual_seed(3)))
    assert int(a.min()) == 1 and int(a.max()) == 5  # the whole interval from the first step
    pol = denoiser("flow")
    pol.enable_prefix_time()
    batch = batch_for([0, 1, 2])
    torch.manual_seed(0)
    loss, logs = ttrtc_loss(pol, batch, 0, 4, delays=torch.tensor([0, 2, 4]))
    assert torch.equal(loss, logs["L_m"])  # weight 1 by default, no extra term for flow
    torch.manual_seed(0)
    loss3, _ = ttrtc_loss(pol, batch, 0, 4, weight=3.0, delays=torch.tensor([0, 2, 4]))
    assert torch.allclose(loss3, 3 * loss)


class _FlowWithExtra(FlowPolicy):
    """A flow policy with an unmasked per-sample term (as ACT's KL), to reach that branch."""

    def training_terms(self, obs, actions, **kw):
        t = super().training_terms(obs, actions, **kw)
        return t._replace(extra=torch.full((actions.shape[0],), 2.0))


def test_ttrtc_loss_adds_the_weighted_extra_term():
    from remac_ft.remac.ttrtc import ttrtc_loss

    torch.manual_seed(0)
    pol = open_gates(_FlowWithExtra(FlowConfig(chunk_size=P, dim=32, num_heads=4, num_layers=1), SM))
    pol.enable_prefix_time()
    batch, d = batch_for([5, 6]), torch.tensor([1, 3])
    torch.manual_seed(1)
    loss, logs = ttrtc_loss(pol, batch, 0, 4, weight=3.0, delays=d)
    assert torch.allclose(loss, 3.0 * (logs["L_m"] + 2.0))


# ---------------------------------------------------------------- adapter files

def test_adapter_saves_as_safetensors_and_loads_only_onto_its_policy(tmp_path):
    import json

    from remac_ft.checkpoint import CheckpointError
    from remac_ft.remac.lora import adapted_policy, load_adapter, save_adapter, wrap_lora

    base = denoiser("flow")
    fresh = copy.deepcopy(base)
    model = wrap_lora(base, 2, 4.0)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "lora_B" in name:
                p.normal_(0, 0.3)
    save_adapter(model, tmp_path / "a")
    files = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert "adapter_model.safetensors" in files and not [f for f in files if f.endswith(".bin")]
    loaded = adapted_policy(load_adapter(copy.deepcopy(fresh), tmp_path / "a")).eval()
    obs, prefix = {"state": torch.randn(2, S)}, torch.randn(2, P, D)
    with torch.no_grad():
        a = adapted_policy(model).eval().predict_chunk(obs, prefix, 2, generator=torch.Generator().manual_seed(0))
        b = loaded.predict_chunk(obs, prefix, 2, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)
    # loaded for inference: nothing trainable
    assert not any(p.requires_grad for p in load_adapter(copy.deepcopy(fresh), tmp_path / "a").parameters())
    with pytest.raises(CheckpointError, match="adapter_config.json missing"):
        load_adapter(copy.deepcopy(fresh), tmp_path / "nothing")
    cfg_path = tmp_path / "a" / "adapter_config.json"
    cfg = json.loads(cfg_path.read_text())
    names = list(cfg["target_modules"])
    # peft may store a regex or name suffixes instead of the full names: both load
    cfg["target_modules"] = "|".join(n.replace(".", r"\.") for n in names)
    cfg_path.write_text(json.dumps(cfg))
    assert torch.equal(adapted_policy(load_adapter(copy.deepcopy(fresh), tmp_path / "a")).eval().predict_chunk(
        obs, prefix, 2, generator=torch.Generator().manual_seed(0)), a)
    cfg["target_modules"] = sorted({n.split(".", 1)[1] for n in names})  # "obs_encoder.state.mlp.fc1", ...
    cfg_path.write_text(json.dumps(cfg))
    load_adapter(copy.deepcopy(fresh), tmp_path / "a")
    other = FlowPolicy(FlowConfig(chunk_size=P, dim=32, num_heads=4, num_layers=1), SM)
    cfg["target_modules"] = ["net.blocks.0.attn.q_proj", "no_such_layer"]
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"adapter targets \[.no_such_layer.\] do not exist in this FlowPolicy; "):
        load_adapter(other, tmp_path / "a")
    cfg["target_modules"] = r"net\.nothing\..*"
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="do not exist"):
        load_adapter(other, tmp_path / "a")


def test_sigma_schedule_defaults():
    assert sigma_at(0.1) == 1.0 and sigma_at(0.5) == pytest.approx(0.5) and sigma_at(0.8) == 0.0
    assert sigma_at(0.3, "constant") == 1.0


# ---------------------------------------------------------------- strategies: arguments reach the sampler

def test_rtc_weights_refuse_a_delay_past_the_prefix():
    from remac_ft.execution.strategies import rtc_weights

    w = rtc_weights(8, 3, 5)
    assert w.dtype == np.float32 and w.tolist() == [1, 1, 1, 1, 1, 0, 0, 0]
    for d in (6, -1):
        with pytest.raises(ValueError, match=f"RTC needs 0 <= d <= P - h, got d={d}, P=8, h=3"):
            rtc_weights(8, 3, d)


def test_bid_cost_measures_the_distance_to_a_nonzero_prefix():
    from remac_ft.execution.strategies import bid_costs

    prefix = np.random.default_rng(0).normal(size=(1, 4, 2))
    samples = np.repeat(prefix[:, None], 2, axis=1).copy()
    samples[0, 1, 0, 1] += 3.0
    np.testing.assert_allclose(bid_costs(samples, prefix, 2, 0.5), [[0.0, 3.0]], atol=1e-12)


def test_bid_strategies_keep_their_name_method_and_sampling_settings():
    from remac_ft.execution.strategies import BidirectionalDecoding, NotApplicable
    from remac_ft.execution.toy import ClockPolicy

    pol = ClockPolicy(P, noise=1.0)
    r = PolicyRunner(pol, identity_stats(1, 2))
    plain = BidirectionalDecoding("bid", r)
    assert (plain.name, plain.method, plain.samples, plain.rho) == ("bid", "none", 16, 0.9)
    strat = make_strategy("remac+bid", remac=r, num_steps=3, init="noise", bid_samples=4, bid_rho=0.5)
    assert (strat.name, strat.method, strat.num_steps, strat.init, strat.samples, strat.rho) == (
        "remac+bid", "hold", 3, "noise", 4, 0.5)
    strat.reset(0)
    prefix = np.ones((2, P, 2), np.float32)
    strat.propose({"state": np.zeros((2, 1), np.float32)}, prefix, np.array([2, 2]), 3)
    call = pol.calls[-1]
    assert call["method"] == "hold" and call["prefix"] is not None and call["prefix"].shape == (8, P, 2)
    assert call["delay"] == 2 and call["num_steps"] == 3 and call["init"] == "noise"
    with pytest.raises(NotApplicable, match="bid is not applicable to the toy_clock policy: it is deterministic"):
        BidirectionalDecoding("bid", PolicyRunner(ClockPolicy(P), identity_stats(1, 2)))


def test_temporal_ensemble_and_delay_argument_reach_the_policy():
    from remac_ft.execution.executor import run_episodes
    from remac_ft.execution.strategies import TemporalEnsemble
    from remac_ft.execution.toy import ClockEnv, ClockPolicy

    pol = ClockPolicy(P)
    r = PolicyRunner(pol, identity_stats(1, 2))
    te = TemporalEnsemble("te", r)
    assert (te.name, te.method, te.te_m) == ("te", "none", 0.01)
    te = make_strategy("te", r, num_steps=3, te_m=0.2)
    assert (te.name, te.num_steps, te.te_m) == ("te", 3, 0.2)
    # prefix held with one delay for the whole batch: a plain int; differing delays: a (B,) tensor
    hold = make_strategy("remac", remac=r)
    logs = run_episodes(ClockEnv(), hold, [7, 8], horizon=3, delay=2, episode_len=6)
    assert [log.seed for log in logs] == [7, 8]
    assert type(pol.calls[-1]["delay"]) is int and pol.calls[-1]["delay"] == 2
    hold.reset(0)
    hold.propose({"state": np.zeros((2, 1), np.float32)}, np.zeros((2, P, 2), np.float32), np.array([1, 3]), 3)
    d = pol.calls[-1]["delay"]
    assert torch.is_tensor(d) and d.dtype == torch.long and d.tolist() == [1, 3]


def test_shape_meta_round_trips_cameras_and_image_size():
    sm = ShapeMeta(state_dim=7, action_dim=4, cameras=("top", "wrist"), image_size=(32, 48))
    d = sm.to_dict()
    assert d == {"state_dim": 7, "action_dim": 4, "cameras": ["top", "wrist"], "image_size": [32, 48]}
    assert ShapeMeta.from_dict(d) == sm
    assert ShapeMeta.from_dict({"state_dim": 3, "action_dim": 2}) == ShapeMeta(3, 2, (), (120, 160))


def test_policy_config_refuses_unknown_keys_with_a_suggestion_and_types_tuples():
    with pytest.raises(ValueError) as ex:
        FlowConfig.from_dict({"chunk_size": 8, "num_layer": 2, "dimm": 3})
    import dataclasses

    valid = f"(valid keys: {', '.join(sorted(f.name for f in dataclasses.fields(FlowConfig)))})"
    assert str(ex.value) == f"unknown key policy.num_layer for FlowConfig; did you mean num_layers? {valid}"
    with pytest.raises(ValueError) as ex:
        FlowConfig.from_dict({"zzz": 1})  # nothing close: no suggestion
    assert str(ex.value) == f"unknown key policy.zzz for FlowConfig {valid}"
    cfg = FlowConfig.from_dict({"image_channels": [8, 16], "image_grid": [2, 2], "dim": 64})
    assert cfg.image_channels == (8, 16) and cfg.image_grid == (2, 2) and cfg.dim == 64


def test_flow_training_reads_the_delay_through_the_mask_embedding():
    from remac_ft.training.module import base_loss

    pol = denoiser("flow", mask_embedding=True)
    with torch.no_grad():
        pol.net.mask_embed.weight.normal_(0, 1.0)
    b = batch_for([1, 2])
    actions = b["actions"]
    t = pol.training_terms(b, actions)
    with torch.no_grad():
        held = pol.training_terms(b, actions, delay=torch.tensor([3, 3]), prefix_input="noisy", noise=t.noise).pred
        free = pol.training_terms(b, actions, delay=torch.tensor([0, 0]), prefix_input="noisy", noise=t.noise).pred
    assert (held - free).abs().max() > 1e-3  # the same input x; only the token mask differs
    loss, logs = base_loss(pol, b)  # the base trainer reads terms.logs
    assert torch.isfinite(loss) and "rec" in logs


def test_uncached_base_samples_use_the_module_steps():
    pol = denoiser("flow").train()
    module = RemacModule(pol, rcfg(sigma_schedule="constant", sigma_value=0.0), num_steps=2, total_steps=10)
    assert module.cache is None  # no dataset_size: nothing to key a cache by
    seen = []
    real = pol.predict_chunk
    pol.predict_chunk = lambda obs, *a, **k: seen.append(k) or real(obs, *a, **k)
    module.compute_losses(batch_for([0, 1]))
    assert [(k.get("num_steps"), k.get("method")) for k in seen] == [(2, "none")]


def test_tuple_typed_config_fields_become_tuples_and_ttrtc_refuses_chunk_time():
    from dataclasses import dataclass, field

    from remac_ft.remac.ttrtc import ttrtc_loss

    @dataclass
    class _Cfg(PolicyConfig):
        sizes: tuple[int, ...] = field(default_factory=lambda: (1, 2))
        names: tuple[str, ...] = field(default_factory=tuple)

    cfg = _Cfg.from_dict({"sizes": [3, 4], "names": ["a"]})
    assert cfg.sizes == (3, 4) and cfg.names == ("a",)
    with pytest.raises(ValueError, match=r"^training-time RTC needs per-token time: call "
                                         r"policy\.enable_prefix_time\(\) first$"):
        ttrtc_loss(denoiser("flow"), batch_for([0]), 0, 2)
