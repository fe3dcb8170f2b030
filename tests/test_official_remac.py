"""The authors' released REMAC (remac.preset=official): the delay-gated adapter, the noisy
prefix, the keep and Charbonnier terms, per-epoch schedules and EMA (remac_ft/remac/gate.py)."""

from __future__ import annotations

import json
import math
import shutil

import pytest
import torch
from omegaconf import OmegaConf
from peft.tuners.lora import LoraLayer
from safetensors.torch import load_file
from torch import nn

from remac_ft.config.loader import ConfigError, load_config
from remac_ft.config.presets import preset_keys
from remac_ft.config.schema import RemacConfig
from remac_ft.policies import ACTConfig, ACTPolicy, FlowConfig, FlowPolicy, ShapeMeta
from remac_ft.policies.base import delay_mask
from remac_ft.remac.gate import GATE_FILE, merge_ungated
from remac_ft.remac.losses import CHARBONNIER_EPS
from remac_ft.remac.module import RemacModule
from remac_ft.remac.schedules import delay_interval, epoch_progress, sigma_at

S, D, P, B = 7, 3, 8, 4
SM = ShapeMeta(state_dim=S, action_dim=D)


def tiny(kind="flow"):
    torch.manual_seed(0)
    if kind == "act":
        return ACTPolicy(ACTConfig(chunk_size=P, dim=16, num_heads=2, vae_layers=1, encoder_layers=1,
                                   decoder_layers=1), SM)
    backbone = "mixer" if kind == "mixer" else "transformer"
    p = FlowPolicy(FlowConfig(chunk_size=P, dim=16, num_heads=2, num_layers=2, num_steps=3, backbone=backbone,
                              mixer_channel_hidden=24, mixer_token_hidden=6), SM)
    with torch.no_grad():  # open the adaLN-Zero gates so every block changes the output
        for n, m in p.named_modules():
            if "adaLN_modulation" in n and isinstance(m, nn.Linear):
                m.weight.normal_(0, 0.3)
    return p


def official(**kw):
    c = OmegaConf.structured(RemacConfig)
    for k, v in preset_keys("official", "flow").items():
        if k.startswith("remac."):
            OmegaConf.update(c, k[len("remac."):], v, merge=False)
    for k, v in kw.items():
        OmegaConf.update(c, k, v, merge=False)
    return c


def batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(B, S, generator=g), "actions": torch.randn(B, P, D, generator=g),
            "is_pad": torch.zeros(B, P, dtype=torch.bool), "index": torch.arange(B)}


def _lora_layers(policy):
    return {n: m for n, m in policy.named_modules() if isinstance(m, LoraLayer)}


@pytest.mark.parametrize("kind", ["flow", "act", "mixer"])
def test_gate_leaves_prefix_rows_the_base_output_in_every_gated_layer(kind):
    """Every gated layer's output on rows < d is exactly its base layer's output on the same
    input (the adapter is off there), and differs on rows >= d (it is on)."""
    module = RemacModule(tiny(kind), official(**({"prefix_input": "clean"} if kind == "act" else {})),
                         num_steps=2, total_steps=10)
    policy = module.policy.eval()
    layers = _lora_layers(policy)
    seen = {}

    def spy(name):
        def hook(mod, args, out):
            seen[name] = (args[0].detach(), out.detach(), mod.base_layer(args[0]).detach())
        return hook

    handles = [layers[n].register_forward_hook(spy(n)) for n in module.gate.layout]
    d = 3
    obs = {"state": torch.randn(2, S)}
    with torch.no_grad():
        policy.predict_chunk(obs, torch.randn(2, P, D), d, method="hold", num_steps=2)
    for h in handles:
        h.remove()
    assert set(seen) == set(module.gate.layout) and len(seen) >= 4
    for name, (x, out, base_out) in seen.items():
        rows = slice(x.shape[1] - P, x.shape[1] - P + d)  # the prefix rows of this layer's tokens
        after = slice(x.shape[1] - P + d, x.shape[1])
        assert torch.equal(out[:, rows], base_out[:, rows]), name
        assert not torch.allclose(out[:, after], base_out[:, after]), name


def test_mask_proj_reaches_only_the_adapter_path():
    module = RemacModule(tiny(), official(), num_steps=2, total_steps=10)
    obs, act = {"state": torch.randn(B, S)}, torch.randn(B, P, D)
    d = torch.full((B,), 2)
    noise = {"eps": torch.randn(B, P, D), "t": torch.rand(B)}

    def outputs():
        with torch.no_grad():
            on = module.policy.training_terms(obs, act, delay=d, prefix_input="noisy", noise=noise).pred
            with module.frozen_base() as base:
                off = base.training_terms(obs, act, delay=d, prefix_input="noisy", noise=noise).pred
        return on, off

    module.policy.eval()
    on0, off0 = outputs()
    with torch.no_grad():
        for lin in module.gate.proj.values():
            lin.bias.add_(1.0)
    on1, off1 = outputs()
    assert torch.equal(off0, off1)  # the base path never sees mask_proj
    assert not torch.allclose(on0[:, 2:], on1[:, 2:])  # the adapter path does
    assert sum(p.numel() for p in module.gate.parameters()) > 0
    opt_params = {id(p) for g in module.configure_optimizers()["optimizer"].param_groups for p in g["params"]}
    assert all(id(p) in opt_params for p in module.gate.parameters())  # and it is trained


def test_official_training_input_noises_the_prefix_rows():
    """remac.prefix_input=noisy (official): rows < d of the network input are x_tau, not the clean A."""
    module = RemacModule(tiny(), official(curriculum=False), num_steps=2, total_steps=10)
    captured = []
    h = module.policy.net.register_forward_pre_hook(lambda m, args: captured.append(args[0].detach()))
    b = batch()
    torch.manual_seed(3)
    module.compute_losses(b)
    h.remove()
    x = captured[0]  # the adapted call's input (the base pass replays it)
    assert torch.equal(captured[0], captured[1])
    assert not torch.allclose(x[:, :2], b["actions"][:, :2], atol=1e-3)  # d >= 1 at step 0 (q = q_max)


def test_keep_and_charbonnier_terms_equal_a_hand_computation():
    torch.manual_seed(0)
    module = RemacModule(tiny(), official(curriculum=False, delta_loss=False, keep_loss=0.5, lambda_m=1.0),
                         num_steps=2, total_steps=10)
    b = batch(1)
    seen = {}
    orig = module.policy.training_terms

    def spy(obs, actions, **kw):
        out = orig(obs, actions, **kw)
        seen.setdefault("terms", out)
        seen.setdefault("delay", kw["delay"])
        return out

    module.policy.__dict__["training_terms"] = spy
    loss, logs = module.compute_losses(b)
    t, d = seen["terms"], seen["delay"]
    with torch.no_grad(), module.frozen_base() as base:
        base_pred = base.training_terms(batch_obs_of(b), b["actions"], delay=d, prefix_input="noisy",
                                        noise=t.noise).pred
    m = delay_mask(d, P)
    rho = ((t.pred - t.target) ** 2 + CHARBONNIER_EPS ** 2).sqrt().sum(-1)
    want_m = ((rho * m).sum(-1) / m.sum(-1).clamp(min=1)).mean()
    want_keep = (((t.pred - base_pred) ** 2) * (1 - m)[..., None]).sum() / (B * P * D)
    assert torch.allclose(logs["L_m"], want_m.detach(), rtol=1e-5)
    assert torch.allclose(logs["L_keep"], want_keep.detach(), rtol=1e-5) and want_keep > 0
    assert torch.allclose(loss, want_m + 0.5 * want_keep, rtol=1e-5)


def batch_obs_of(b):
    return {"state": b["state"]}


def test_per_epoch_schedules_are_the_released_codes():
    # d ~ U{floor(4 (1 - e / 32)) .. 4}: epoch 1 already allows d = 3 (round would keep 4)
    p = epoch_progress(1.5 / 32, 32)
    assert p == 1 / 32 and delay_interval(p, 0, 4, True, "floor") == (3, 4)
    assert delay_interval(p, 0, 4, True, "round") == (4, 4)
    # sigma: 1 -> 0.6 over 4 of 32 epochs, held 15 %, then linear to 0 (half_cheetah)
    kw = dict(value=0.6, warmup=4 / 32, final=0.0, hold=0.15)
    assert sigma_at(0.0, "ramp_hold", **kw) == 1.0
    assert math.isclose(sigma_at(2 / 32, "ramp_hold", **kw), 0.8)
    assert math.isclose(sigma_at(0.2, "ramp_hold", **kw), 0.6)
    assert math.isclose(sigma_at(31 / 32, "ramp_hold", **kw), 0.6 * (1 - (31 / 32 - 0.275) / 0.725), rel_tol=1e-6)
    # inside the module: progress past one half anneals q and sigma as the schedule says
    module = RemacModule(tiny(), official(), num_steps=2, total_steps=64)
    module.trainer_step = 0
    type(module).global_step = property(lambda self: self.trainer_step)
    try:
        module.trainer_step = 40  # progress 0.625 -> epoch 20 of 32
        _, logs = module.compute_losses(batch())
        assert logs["q"] == math.floor(4 * (1 - 20 / 32))
        assert math.isclose(float(logs["sigma"]), sigma_at(20 / 32, "ramp_hold", value=1.0, warmup=0.125,
                                                           final=0.0, hold=0.15))
    finally:
        del type(module).global_step


def test_preset_official_resolves_and_validates():
    cfg = load_config(["recipe=flow_transfer_cube", "smoke=true", "remac.preset=official"], command="fit")
    assert cfg.remac.adapter_gate == "mask" and cfg.remac.prefix_input == "noisy"
    assert cfg.remac.keep_loss == 0.01 and cfg.remac.ema == 0.999 and cfg.sampling.init == "prefix"
    with pytest.raises(ConfigError, match="adapter_gate=mask"):
        load_config(["recipe=flow_transfer_cube", "smoke=true", "remac.mask_proj=true"], command="fit")
    with pytest.raises(ConfigError, match="remac.ema"):
        load_config(["recipe=flow_transfer_cube", "smoke=true", "remac.ema=1.5"], command="fit")


@pytest.fixture(scope="module")
def official_run(tc_demos, tmp_path_factory):
    from remac_ft.remac.fit import run_finetune
    from remac_ft.training.pretrain import run_pretrain

    run = tmp_path_factory.mktemp("official")
    cfg = load_config(["recipe=flow_transfer_cube", "smoke=true", f"data.dir={tc_demos}", f"run_dir={run}",
                       "logger=none", "data.episodes=2", "pretrain.max_steps=6", "remac.train.max_steps=5",
                       "remac.preset=official", "remac.ema=0.5", "remac.train.optim.lr=0.05"], command="fit")
    run_pretrain(cfg)
    run_finetune(cfg)
    return run, cfg


def test_ema_weights_are_saved_and_evaluated(official_run):
    """The adapter written (and loaded for evaluation) is the EMA of the trained weights, not the last step's."""
    from remac_ft.runs import load_run

    run, _ = official_run
    ckpt = torch.load(next((run / "lightning_remac").rglob("last.ckpt")), map_location="cpu", weights_only=False)
    ema_state = next(v for k, v in ckpt["callbacks"].items() if k.startswith("EMA"))["shadow"]
    last = ckpt["state_dict"]
    saved = load_file(str(run / "remac" / "adapter" / "adapter_model.safetensors"))
    some = [k for k in ema_state if "lora_B" in k][:3]
    assert some
    for k in some:
        sk = next(s for s in saved if s.replace(".weight", "") in k.replace(".default", ""))
        assert torch.allclose(saved[sk], ema_state[k]) and (saved[sk] - last[k]).abs().max() > 1e-4
    # evaluation loads the gated adapter (not merged) with the saved gate weights, folded per row
    from remac_ft.remac.export import load_remac

    gate = load_file(str(run / "remac" / "adapter" / GATE_FILE))
    model, _, _, _ = load_remac(run / "remac")
    hooked = model.base_model.model
    for k, v in gate.items():
        assert torch.equal(hooked.row_gate.state_dict()[k], v)
    pol = load_run(run).remac[0]
    assert "row_mask" in pol.__dict__ and not _lora_layers(pol)
    obs = {"state": torch.randn(2, pol.shape_meta.state_dim)}
    prefix = torch.randn(2, pol.chunk_size, pol.shape_meta.action_dim)
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    with torch.no_grad():
        a = hooked.eval().predict_chunk(obs, prefix, 2, method="hold", generator=g())
        b = pol.predict_chunk(obs, prefix, 2, method="hold", generator=g())
    assert torch.allclose(a, b, atol=1e-5)


def test_merge_writes_the_merged_ungated_checkpoint_equal_at_d0(official_run, tmp_path, capsys):
    from remac_ft.checkpoint import load_policy
    from remac_ft.remac.export import load_remac
    from remac_ft.remac.merge import run_merge

    run, cfg = official_run
    cfg = cfg.copy()
    cfg.ckpt, cfg.out = str(run), str(tmp_path / "merged")
    out = run_merge(cfg)
    said = capsys.readouterr().out
    assert "MERGED-UNGATED" in said and "with a held prefix" in said
    extra = json.loads((out / "config.json").read_text())
    assert extra["merged_ungated"] is True and extra["gated_vs_merged_d2_max_abs"] > 0
    merged, _, _ = load_policy(out)  # reloaded from disk, both of them
    model, _, _, _ = load_remac(run / "remac")
    gated = model.base_model.model.eval()
    obs = {"state": torch.randn(3, merged.shape_meta.state_dim)}
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    with torch.no_grad():
        a = gated.predict_chunk(obs, None, 0, method="none", generator=g())
        b = merged.eval().predict_chunk(obs, None, 0, method="none", generator=g())
    assert torch.allclose(a, b, atol=1e-5)
    shutil.rmtree(out)


def test_merge_ungated_folds_mask_proj_into_the_bias():
    module = RemacModule(tiny(), official(lora_dropout=0.0), num_steps=2, total_steps=10)
    policy = module.policy.eval()
    obs = {"state": torch.randn(2, S)}
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    with torch.no_grad():
        want = policy.predict_chunk(obs, None, 0, method="none", generator=g())
        merged = merge_ungated(module.peft, module.gate)
        got = merged.predict_chunk(obs, None, 0, method="none", generator=g())
    assert torch.allclose(want, got, atol=1e-5)
    assert not _lora_layers(merged) and "row_gate" not in merged.__dict__


@pytest.mark.parametrize("kind", ["flow", "act", "mixer"])
def test_fused_gated_adapter_gives_the_hooked_outputs_and_keeps_the_fingerprint(kind):
    """remac.fused: the per-row folded layers give the hooked gated adapter's chunks (held
    prefix, per-sample delays, no prefix), without peft or hooks, under the same fingerprint."""
    from remac_ft.checkpoint import policy_fingerprint, weights_fingerprint
    from remac_ft.remac.fused import RowGatedLinear, fuse_gated

    module = RemacModule(tiny(kind), official(**({"prefix_input": "clean"} if kind == "act" else {})),
                         num_steps=2, total_steps=10)
    with torch.no_grad():
        for lin in module.gate.proj.values():
            lin.bias.normal_(0, 0.5)  # a mask projection that matters
    policy = module.policy.eval()
    obs, prefix = {"state": torch.randn(2, S)}, torch.randn(2, P, D)
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    # one delay for the batch (the held block), per-sample delays (per token), none held, no prefix
    calls = [(prefix, 3), (prefix, torch.tensor([2, 2])), (prefix, torch.tensor([0, 5])), (prefix, 0), (None, 0)]

    def chunks(pol):
        with torch.no_grad():
            return [pol.predict_chunk(obs, pre, d, method="hold" if pre is not None else "none", generator=g())
                    for pre, d in calls]

    want = chunks(policy)
    fp = weights_fingerprint(policy.state_dict())
    fused = fuse_gated(module.peft, module.gate, source_fingerprint=fp)
    assert not _lora_layers(fused) and "row_gate" not in fused.__dict__
    gated = [n for n, m in fused.named_modules() if isinstance(m, RowGatedLinear)]
    assert sorted(gated) == sorted(module.gate.layout)
    for w, got in zip(want, chunks(fused)):
        assert torch.allclose(w, got, atol=1e-5), (w - got).abs().max()
    if kind != "act":
        assert torch.equal(want[0][:, :3], prefix[:, :3])  # the held rows stay the prefix
    assert policy_fingerprint(fused) == fp != weights_fingerprint(fused.state_dict())


def test_row_mask_names_one_held_block_only_when_the_batch_shares_its_delay():
    """gate.RowMask.held_span: the fused layers' fast path (one block of held tokens) is taken
    for one delay across the batch, in both layouts, and refused for per-sample delays."""
    from remac_ft.policies.base import delay_mask
    from remac_ft.remac.gate import RowMask

    holder, x_rows, x_tail = RowMask(P), torch.zeros(2, P, 4), torch.zeros(2, P + 3, 4)
    for d, rows, tail in [(3, (0, 3), (3, 6)), (0, (0, 0), (3, 3)), (torch.tensor([2, 2]), (0, 2), (3, 5)),
                          (torch.tensor([0, 5]), None, None)]:
        with holder.rows(delay_mask(d, P, 2)):
            assert holder.held_span(x_rows, "rows") == rows and holder.held_span(x_tail, "tail") == tail
    with holder.rows(torch.tensor([[1.0, 0.0] + [1.0] * (P - 2)] * 2)):  # held, but not the leading rows
        assert holder.held_span(x_rows, "rows") is None
    assert holder.held_span(x_rows, "rows") is None  # no mask: nothing held, the layer's plain path
    with holder.rows(delay_mask(3, P, 2)), pytest.raises(ValueError, match="tail"):
        holder.held_span(torch.zeros(2, P - 1, 4), "tail")  # fewer tokens than rows: refused, not sliced


def test_mixer_backbone_is_the_released_network_behind_the_same_contract():
    """policy.backbone=mixer: token mixing across rows (ungated adapter), channel mixing per row
    (gated), prefix-held sampling exact, per-token time and a training step through REMAC."""
    p = tiny("mixer")
    assert {n for n, v in p.gate_layout().items()} == {"net.in_proj", "net.head"} | {
        f"net.blocks.{i}.channel_{io}" for i in range(2) for io in ("in", "out")}
    assert "net.blocks.0.token_in" in p.default_lora_targets()  # adapted, not gated
    obs, prefix = {"state": torch.randn(2, S)}, torch.randn(2, P, D)
    a = p.predict_chunk(obs, prefix, 3, method="hold")
    assert torch.equal(a[:, :3], prefix[:, :3])
    # token mixing: a later row changes an earlier row's output (a per-row network could not)
    x = torch.randn(1, P, D)
    t = torch.full((1,), 0.5)
    tok = p.net.obs_encoder({"state": torch.randn(1, S)})
    y0 = p.net(x, tok, t)
    x2 = x.clone()
    x2[:, -1] += 1.0
    assert not torch.allclose(p.net(x2, tok, t)[:, 0], y0[:, 0])
    p.enable_prefix_time()
    b = p.predict_chunk(obs, prefix, 3, method="hold")
    assert not torch.allclose(a[:, 3:], b[:, 3:])  # the held rows now carry the clean time
    module = RemacModule(tiny("mixer"), official(), num_steps=2, total_steps=10)
    loss, _ = module.compute_losses(batch())
    loss.backward()
    assert all(p.grad is not None for p in module.gate.parameters())
    with pytest.raises(ValueError, match="state observations only"):
        FlowPolicy(FlowConfig(chunk_size=P, dim=16, backbone="mixer"), ShapeMeta(7, 3, cameras=("top",)))
    with pytest.raises(ValueError, match="policy.backbone must be one of"):
        FlowPolicy(FlowConfig(chunk_size=P, dim=16, backbone="mlp"), SM)


def test_official_with_act_prefix_conditioning_needs_the_clean_prefix():
    """The official preset withholds the clean prefix (prefix_input=noisy); ACT's prefix input
    is fed exactly those rows, so the pair is refused at config time, not at the first step."""
    with pytest.raises(ConfigError, match="prefix_input=clean"):
        load_config(["recipe=act_transfer_cube", "remac.preset=official", "remac.prefix_conditioning=true"],
                    command="fit")
    cfg = load_config(["recipe=act_transfer_cube", "remac.preset=official", "remac.prefix_conditioning=true",
                       "remac.prefix_input=clean"], command="fit")
    assert cfg.remac.prefix_input == "clean" and cfg.remac.adapter_gate == "mask"
