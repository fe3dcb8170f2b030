"""ACT's prefix input (policies/act/prefix.py): zero-init equivalence, only rows < d, held
rows exact, REMAC trains it beside LoRA and the merge keeps it."""

from __future__ import annotations

import copy
import json

import pytest
import torch
from omegaconf import OmegaConf

from remac_ft.checkpoint import load_policy, save_policy, weights_fingerprint
from remac_ft.config.schema import RemacConfig
from remac_ft.policies import ACTConfig, ACTPolicy, FlowConfig, FlowPolicy, ShapeMeta
from remac_ft.remac.export import load_remac, save_remac
from remac_ft.remac.lora import adapted_policy, merge, trainable_fraction, wrap_lora
from remac_ft.remac.merge import TOLERANCE, policy_outputs, probe_batch
from remac_ft.remac.module import RemacModule

S, D, P, B, DIM = 35, 14, 8, 6, 32
SM = ShapeMeta(state_dim=S, action_dim=D)


def act(prefix_conditioning=False) -> ACTPolicy:
    torch.manual_seed(0)
    return ACTPolicy(ACTConfig(chunk_size=P, dim=DIM, num_heads=4, vae_layers=1, encoder_layers=1,
                               decoder_layers=1, prefix_conditioning=prefix_conditioning), SM).eval()


def randomize_prefix_input(policy: ACTPolicy) -> None:
    """Non-zero prefix-input weights, as after training, so the prefix has an effect."""
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in policy.prefix_in.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.5)


def stats():
    return {k: torch.zeros(S if k.startswith("state") else D) + (1.0 if k.endswith("std") else 0.0)
            for k in ("state_mean", "state_std", "action_mean", "action_std")}


def data(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(b, S, generator=g)}, torch.randn(b, P, D, generator=g)


def test_zero_init_reproduces_an_existing_checkpoint(tmp_path):
    # an ACT checkpoint written before the prefix input existed: no key in its config
    save_policy(tmp_path / "base", act(), stats())
    cfg_file = tmp_path / "base" / "config.json"
    cfg = json.loads(cfg_file.read_text())
    del cfg["policy"]["prefix_conditioning"]
    cfg_file.write_text(json.dumps(cfg))
    old, _, _ = load_policy(tmp_path / "base")  # loads unchanged
    assert old.prefix_in is None and not old.config.prefix_conditioning
    new = copy.deepcopy(old)
    new.enable_prefix_conditioning()
    assert new.prefix_in is not None and new.config.prefix_conditioning
    obs, prefix = data(4)
    delay = torch.tensor([0, 2, 5, 7])
    with torch.no_grad():
        for method in ("hold", "none"):
            diff = (new.predict_chunk(obs, prefix, delay, method=method)
                    - old.predict_chunk(obs, prefix, delay, method=method)).abs().max().item()
            assert diff <= 1e-6
        actions = torch.randn(4, P, D)
        t_old = old.training_terms(obs, actions, clean=prefix, delay=delay)
        t_new = new.training_terms(obs, actions, clean=prefix, delay=delay, noise=t_old.noise)
        assert (t_new.pred - t_old.pred).abs().max().item() <= 1e-6
    # a policy built with the flag and the old weights loaded strictly fails: the weights lack it
    with pytest.raises(RuntimeError, match="prefix_in"):
        act(prefix_conditioning=True).load_state_dict(old.state_dict())


def test_prefix_reaches_the_decoder_only_for_rows_below_d():
    policy = act(prefix_conditioning=True)
    randomize_prefix_input(policy)
    obs, prefix = data(2)
    d = 3
    changed_late = prefix.clone()
    changed_late[:, d:] += torch.randn_like(changed_late[:, d:]) * 5  # rows >= d: never read
    changed_early = prefix.clone()
    changed_early[:, :d] += 1.0  # rows < d: read
    with torch.no_grad():
        a = policy.predict_chunk(obs, prefix, d)
        assert torch.equal(policy.predict_chunk(obs, changed_late, d), a)
        b = policy.predict_chunk(obs, changed_early, d)
        assert (b[:, d:] - a[:, d:]).abs().max() > 1e-3  # the generated rows continue the prefix
        # training: the decoder's prefix input is rows < d of ``clean`` (A_mix), per sample
        # (the CVAE encoder reads the whole clean chunk, so fix z to look at the decoder alone)
        actions = torch.randn(2, P, D)
        delays = torch.tensor([d, 5])
        t = policy.training_terms(obs, actions, clean=prefix, delay=delays)
        mu, logvar = policy.vae_encoder(obs["state"], prefix)
        z = mu + (0.5 * logvar).exp() * t.noise["z_eps"]
        assert torch.equal(policy._decode(obs, z, prefix, delays), t.pred)
        late = prefix.clone()
        late[0, d:] += 3.0
        late[1, 5:] += 3.0
        assert torch.equal(policy._decode(obs, z, late, delays), t.pred)
        early = prefix.clone()
        early[1, :5] += 1.0
        pred2 = policy._decode(obs, z, early, delays)
        assert torch.equal(pred2[0], t.pred[0]) and (pred2[1] - t.pred[1]).abs().max() > 1e-3
        # "none" ignores the prefix; d = 0 sees no prefix row either
        assert torch.equal(policy.predict_chunk(obs, changed_early, d, method="none"),
                           policy.predict_chunk(obs, prefix, d, method="none"))
        assert torch.equal(policy.predict_chunk(obs, changed_early, 0), policy.predict_chunk(obs, prefix, 0))


def test_held_rows_returned_exactly():
    policy = act(prefix_conditioning=True)
    randomize_prefix_input(policy)
    obs, prefix = data(3)
    delay = torch.tensor([1, 4, 7])
    with torch.no_grad():
        a = policy.predict_chunk(obs, prefix, delay)
    for i, d in enumerate(delay.tolist()):
        assert torch.equal(a[i, :d], prefix[i, :d])
        assert not torch.equal(a[i, d:], prefix[i, d:])


def _batch(seed):
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(B, S, generator=g), "actions": torch.randn(B, P, D, generator=g),
            "is_pad": torch.zeros(B, P, dtype=torch.bool), "index": torch.arange(B)}


def test_remac_trains_the_prefix_input_and_merge_keeps_it(tmp_path):
    policy = act()
    reference = copy.deepcopy(policy)
    rc = OmegaConf.structured(RemacConfig)
    rc.q_max, rc.prefix_conditioning = 4, True
    rc.train.optim.warmup_steps, rc.train.optim.lr = 0, 1e-2
    module = RemacModule(policy, rc, total_steps=10, dataset_size=B)
    names = [n for n, p in module.peft.named_parameters() if p.requires_grad and "prefix_in" in n]
    n_prefix = sum(p.numel() for n, p in module.peft.named_parameters() if n in names)
    assert n_prefix == D * DIM + DIM + 2 * DIM  # projection + bias + held/generate embedding
    lora = [n for n, p in module.peft.named_parameters() if p.requires_grad and "lora_" in n]
    n_train, _ = trainable_fraction(module.peft)
    assert n_train == n_prefix + sum(p.numel() for n, p in module.peft.named_parameters() if n in lora)
    assert not any("prefix_in" in n and "lora_" in n for n in lora)  # trained whole, not through LoRA
    opt = module.configure_optimizers()["optimizer"]
    module.policy.train()
    for i in range(3):
        loss, _ = module.compute_losses(_batch(i))
        opt.zero_grad()
        loss.backward()
        module.on_after_backward()  # every trainable parameter, the prefix input's too, got a gradient
        opt.step()
    params = dict(module.peft.named_parameters())
    assert all(params[n].abs().sum() > 0 for n in names)  # moved off their zero init
    obs, prefix = data(3)
    with module.frozen_base() as base:  # adapter off: the zero copy, i.e. exactly the base
        assert torch.equal(base.predict_chunk(obs, prefix, 3), reference.predict_chunk(obs, prefix, 3))
    save_policy(tmp_path / "base", reference, stats())
    save_remac(tmp_path / "remac", module.peft, stats(), tmp_path / "base",
               weights_fingerprint(reference.state_dict()),
               remac_cfg={"q_max": 4, "prefix_conditioning": True}, sampling_cfg={}, metrics={})
    with torch.no_grad():
        adapted = adapted_policy(module.peft).eval()
        expected = adapted.predict_chunk(obs, prefix, 3)
        assert (expected[:, 3:] - reference.predict_chunk(obs, prefix, 3)[:, 3:]).abs().max() > 1e-4
    loaded, _, _, _ = load_remac(tmp_path / "remac")
    probe = probe_batch(adapted_policy(loaded))
    chunk_a, pred_a, noise = policy_outputs(adapted_policy(loaded), probe)
    merged = merge(loaded).eval()
    assert merged.config.prefix_conditioning and merged.prefix_in is not None
    chunk_m, pred_m, _ = policy_outputs(merged, probe, noise)
    assert max((chunk_a - chunk_m).abs().max().item(), (pred_a - pred_m).abs().max().item()) <= TOLERANCE
    with torch.no_grad():
        assert (merged.predict_chunk(obs, prefix, 3) - expected).abs().max().item() <= 1e-5
    save_policy(tmp_path / "merged", merged, stats())
    again, _, _ = load_policy(tmp_path / "merged")
    with torch.no_grad():
        assert torch.equal(again.predict_chunk(obs, prefix, 3), merged.predict_chunk(obs, prefix, 3))


def test_prefix_conditioning_errors():
    flow = FlowPolicy(FlowConfig(chunk_size=P, dim=32, num_heads=4, num_layers=1, num_steps=3), SM)
    with pytest.raises(NotImplementedError, match="prefix_conditioning is not supported by the flow"):
        wrap_lora(flow, prefix_conditioning=True)
    with pytest.raises(ValueError, match="trained whole"):
        wrap_lora(act(), targets=["action_head", "prefix_in.proj"], prefix_conditioning=True)
    policy = act(prefix_conditioning=True)
    obs, prefix = data(2)
    with pytest.raises(ValueError, match="prefix must be"):
        policy.predict_chunk(obs, prefix[:, :4], 2)


def test_prefix_conditioning_config_check():
    from remac_ft.config import load_config
    from remac_ft.config.loader import ConfigError

    cfg = load_config(["recipe=act_transfer_cube", "remac.prefix_conditioning=true"], command="fit")
    assert cfg.remac.prefix_conditioning is True
    with pytest.raises(ConfigError, match="not supported by the flow policy"):
        load_config(["recipe=flow_transfer_cube", "remac.prefix_conditioning=true"], command="fit")
