"""RemacModule, LoRA wrapping, merge and a user's own policy through the Python API."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import lightning as L
import pytest
import torch
from omegaconf import OmegaConf
from torch import nn

from remac_ft.checkpoint import load_policy, save_policy, weights_fingerprint
from remac_ft.config.schema import RemacConfig
from remac_ft.policies import ACTConfig, ACTPolicy, FlowConfig, FlowPolicy, ShapeMeta
from remac_ft.policies.base import ChunkPolicy, PolicyConfig, TrainTerms, check_method
from remac_ft.policies.registry import register_policy
from remac_ft.remac.lora import adapted_policy, merge, wrap_lora
from remac_ft.remac.module import RemacModule

S, D, P, B = 35, 14, 8, 6
SM = ShapeMeta(state_dim=S, action_dim=D)



def tiny(kind="flow"):
    torch.manual_seed(0)
    if kind == "flow":
        p = FlowPolicy(FlowConfig(chunk_size=P, dim=32, num_heads=4, num_layers=1, num_steps=3), SM)
        with torch.no_grad():  # open the adaLN-Zero gates so every layer is on the loss path
            for n, m in p.named_modules():
                if "adaLN_modulation" in n and isinstance(m, nn.Linear):
                    m.weight.normal_(0, 0.05)
        return p
    return ACTPolicy(ACTConfig(chunk_size=P, dim=32, num_heads=4, vae_layers=1, encoder_layers=1,
                               decoder_layers=1), SM)


def rcfg(**kw):
    c = OmegaConf.structured(RemacConfig)
    c.train.optim.warmup_steps = 0
    c.train.optim.lr = 1e-2
    for k, v in kw.items():
        OmegaConf.update(c, k, v)
    return c


def make_batch(b=B, seed=0, pad_last=2):
    g = torch.Generator().manual_seed(seed)
    is_pad = torch.zeros(b, P, dtype=torch.bool)
    is_pad[0, -pad_last:] = True
    return {"state": torch.randn(b, S, generator=g), "actions": torch.randn(b, P, D, generator=g),
            "is_pad": is_pad, "index": torch.arange(b)}


def train_steps(module: RemacModule, n: int = 3):
    opt = module.configure_optimizers()["optimizer"]
    for i in range(n):
        loss, logs = module.compute_losses(make_batch(seed=i))
        opt.zero_grad()
        loss.backward()
        module.on_after_backward()
        opt.step()
    return logs


@pytest.mark.parametrize("kind", ["flow", "act"])
def test_training_changes_only_lora_parameters(kind):
    policy = tiny(kind)
    base_before = copy.deepcopy(policy.state_dict())
    module = RemacModule(policy, rcfg(), num_steps=3, total_steps=10, dataset_size=B)
    lora_before = {k: v.clone() for k, v in module.lora_state().items()}
    assert lora_before and all("lora_" in k for k in lora_before)
    train_steps(module)
    after = module.lora_state()
    assert any(not torch.equal(after[k], lora_before[k]) for k in after)  # LoRA moved
    merged_free = {k.replace("base_model.model.", "").replace(".base_layer", ""): v
                   for k, v in module.peft.state_dict().items() if "lora_" not in k}
    for k, v in base_before.items():  # base weights byte-identical
        assert torch.equal(merged_free[k], v), k


def test_disabled_adapter_reproduces_base_and_merge_matches_adapted():
    policy = tiny("flow")
    reference = copy.deepcopy(policy).eval()
    module = RemacModule(policy, rcfg(), num_steps=3, total_steps=10, dataset_size=B)
    train_steps(module, 4)
    obs = {"state": torch.randn(4, S)}
    prefix = torch.randn(4, P, D)

    def sample(p):
        return p.predict_chunk(obs, prefix, 2, generator=torch.Generator().manual_seed(3))

    with module.frozen_base() as base:
        assert torch.equal(sample(base), sample(reference))
    adapted = adapted_policy(module.peft).eval()
    with torch.no_grad():
        out_adapted = sample(adapted)
    assert not torch.allclose(out_adapted, sample(reference))  # the adapter does something
    merged = merge(module.peft).eval()
    assert type(merged) is FlowPolicy and not any("lora" in n for n, _ in merged.named_modules())
    assert (sample(merged) - out_adapted).abs().max().item() <= 1e-5


def test_self_conditioning_only_for_gamma_zero_and_cached():
    policy = tiny("flow")
    module = RemacModule(policy, rcfg(sigma_schedule="constant", sigma_value=0.5), num_steps=3,
                         total_steps=10, dataset_size=B)
    calls = []
    orig = policy.predict_chunk

    def spy(obs, *a, **k):
        calls.append(obs["state"].shape[0])
        return orig(obs, *a, **k)

    policy.predict_chunk = spy
    torch.manual_seed(0)
    _, logs = module.compute_losses(make_batch())
    n_self = round(float(logs["self_cond_frac"]) * B)
    assert 0 < n_self < B and calls == [n_self]  # A~ only for the gamma = 0 samples
    module.compute_losses(make_batch())
    assert sum(calls) <= B  # a second pass reuses the cache for seen indices
    # a validation batch has its own indices 0..B-1: it must neither read nor fill the cache
    before, filled = module.cache.clone(), module.cached.clone()
    val = make_batch(seed=1)
    module.validation_step(val, 0)
    assert torch.equal(module.cache, before) and torch.equal(module.cached, filled)
    module_all_gt = RemacModule(tiny("flow"), rcfg(sigma_schedule="constant", sigma_value=1.0), num_steps=3,
                                total_steps=10, dataset_size=B)
    _, logs = module_all_gt.compute_losses(make_batch())
    assert float(logs["self_cond_frac"]) == 0.0


@pytest.mark.parametrize("rows", ["all", "prefix"])
def test_self_cond_rows_decides_which_rows_take_the_base_sample(rows):
    # sigma = 0: every sample self-conditions; at step 0 the annealed interval is [q_max, q_max]
    module = RemacModule(tiny("flow"), rcfg(sigma_schedule="constant", sigma_value=0.0, self_cond_rows=rows),
                         num_steps=3, total_steps=10, dataset_size=B)
    seen, orig_terms, orig_base = {}, module.policy.training_terms, module.base_samples

    def terms_spy(obs, actions, *, clean=None, **k):
        seen["clean"] = clean.detach().clone()
        return orig_terms(obs, actions, clean=clean, **k)

    def base_spy(*a, **k):
        seen["a_tilde"] = orig_base(*a, **k).detach().clone()
        return seen["a_tilde"]

    module.policy.training_terms, module.base_samples = terms_spy, base_spy
    batch = make_batch()
    _, logs = module.compute_losses(batch)
    d = int(logs["q"])
    assert d == 4 and float(logs["self_cond_frac"]) == 1.0
    clean, a_tilde, actions = seen["clean"], seen["a_tilde"], batch["actions"]
    assert torch.equal(clean[:, :d], a_tilde[:, :d])  # the prefix input is the base's sample
    if rows == "all":
        assert torch.equal(clean[:, d:], a_tilde[:, d:])  # SPEC eq. 4: the whole chunk
    else:
        assert torch.equal(clean[:, d:], actions[:, d:])  # trained rows keep the ground truth
        assert not torch.equal(a_tilde[:, d:], actions[:, d:])


def test_logged_terms_and_identity_in_training():
    module = RemacModule(tiny("flow"), rcfg(), num_steps=3, total_steps=10, dataset_size=B)
    _, logs = module.compute_losses(make_batch())
    assert {"L_m", "L_delta", "sigma", "q", "d_mean", "self_cond_frac"} <= set(logs)
    assert torch.allclose(logs["L_m"], logs["L_delta"], atol=1e-6)  # SPEC: L_delta == L_m
    assert logs["q"] == 4.0 and float(logs["d_mean"]) == 4.0  # interval starts at [q_max, q_max]
    # remac.anneal_delays=false: the whole [q_min, q_max] from the first step
    whole = RemacModule(tiny("flow"), rcfg(anneal_delays=False), num_steps=3, total_steps=10, dataset_size=B)
    _, logs = whole.compute_losses(make_batch())
    assert logs["q"] == 0.0 and float(logs["d_mean"]) < 4.0


def test_plain_lora_baseline_uses_the_ordinary_loss():
    module = RemacModule(tiny("flow"), rcfg(prefix_mask=False, curriculum=False, delta_loss=False),
                         num_steps=3, total_steps=10, dataset_size=B)
    _, logs = module.compute_losses(make_batch())
    assert float(logs["d_mean"]) == 0.0 and "L_delta" not in logs and "sigma" not in logs


def test_bad_settings_fail_loudly():
    with pytest.raises(ValueError, match="q_max < chunk_size"):
        RemacModule(tiny("flow"), rcfg(q_max=P), total_steps=1)
    with pytest.raises(ValueError, match="nn.Linear"):
        wrap_lora(tiny("flow"), targets=["net"])
    with pytest.raises(ValueError, match="matches no module"):
        wrap_lora(tiny("flow"), targets=["no_such_layer"])


# ------------------------------------------------------------------ a user's own policy

@dataclass
class MLPConfig(PolicyConfig):
    chunk_size: int = P
    hidden: int = 32


@register_policy
class MLPChunkPolicy(ChunkPolicy):
    """The smallest policy that fits the contract: an MLP regressing the whole chunk."""

    policy_type = "test_mlp"
    config_class = MLPConfig
    stochastic = False

    def __init__(self, config, shape_meta):
        super().__init__(config, shape_meta)
        self.body = nn.Sequential(nn.Linear(shape_meta.state_dim, config.hidden), nn.ReLU())
        self.head = nn.Linear(config.hidden, config.chunk_size * shape_meta.action_dim)
        self.unused = nn.Linear(3, 3)  # not on the loss path

    def training_terms(self, obs, actions, *, clean=None, delay=None, prefix_input="clean", noise=None):
        pred = self.head(self.body(obs["state"])).view(-1, self.chunk_size, self.action_dim)
        return TrainTerms(pred, actions, "l1", None, {}, {})

    def predict_chunk(self, obs, prefix=None, delay=0, *, method="hold", **kw):
        check_method(self, method)
        out = self.head(self.body(obs["state"])).view(-1, self.chunk_size, self.action_dim)
        if prefix is not None and method == "hold" and int(delay) > 0:
            out = out.clone()
            out[:, : int(delay)] = prefix[:, : int(delay)]
        return out

    def default_lora_targets(self):
        return ["body.0", "head"]


class _Loader(torch.utils.data.Dataset):
    def __len__(self):
        return 16

    def __getitem__(self, i):
        g = torch.Generator().manual_seed(i)
        return {"state": torch.randn(S, generator=g), "actions": torch.randn(P, D, generator=g),
                "is_pad": torch.zeros(P, dtype=torch.bool), "index": i}


def test_custom_policy_pretrains_finetunes_and_round_trips(tmp_path):
    from remac_ft.config.schema import TrainConfig
    from remac_ft.training.module import PolicyTrainingModule

    policy = MLPChunkPolicy(MLPConfig(), SM)
    dl = torch.utils.data.DataLoader(_Loader(), batch_size=8)
    tcfg = OmegaConf.structured(TrainConfig(max_steps=4))
    tcfg.optim.warmup_steps = 0
    trainer = L.Trainer(max_steps=4, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, accelerator="cpu")
    trainer.fit(PolicyTrainingModule(policy, tcfg, 4), dl)
    stats = {k: torch.zeros(S if k.startswith("state") else D) + (1.0 if k.endswith("std") else 0.0)
             for k in ("state_mean", "state_std", "action_mean", "action_std")}
    save_policy(tmp_path / "base", policy, stats)
    loaded, _, _ = load_policy(tmp_path / "base")
    assert weights_fingerprint(loaded.state_dict()) == weights_fingerprint(policy.state_dict())
    module = RemacModule(loaded, rcfg(), total_steps=4, dataset_size=16)
    trainer = L.Trainer(max_steps=4, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, accelerator="cpu")
    trainer.fit(module, dl)
    assert trainer.global_step == 4
    # targeting a module off the loss path fails loudly on the first backward pass
    bad = RemacModule(MLPChunkPolicy(MLPConfig(), SM), rcfg(**{"target_modules": ["head", "unused"]}),
                      total_steps=4, dataset_size=16)
    trainer = L.Trainer(max_steps=2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, accelerator="cpu")
    with pytest.raises(RuntimeError, match="received no gradient"):
        trainer.fit(bad, dl)


def test_mask_embedding_trains_and_merges(tmp_path):
    from remac_ft.remac.export import load_remac, save_remac

    policy = tiny("flow")
    reference = copy.deepcopy(policy).eval()
    module = RemacModule(policy, rcfg(mask_embedding=True), num_steps=3, total_steps=10, dataset_size=B)
    emb = [n for n, p in module.peft.named_parameters() if p.requires_grad and "mask_embed" in n]
    assert emb  # trained beside the LoRA matrices
    train_steps(module, 3)
    trained = dict(module.peft.named_parameters())[emb[0]]
    assert trained.abs().sum() > 0  # moved away from its zero init
    obs, prefix = {"state": torch.randn(3, S)}, torch.randn(3, P, D)

    def sample(p):
        return p.predict_chunk(obs, prefix, 3, generator=torch.Generator().manual_seed(0))

    with module.frozen_base() as base:
        assert torch.equal(sample(base), sample(reference))  # base reproduced exactly
    stats = {k: torch.zeros(S if k.startswith("state") else D) + (1.0 if k.endswith("std") else 0.0)
             for k in ("state_mean", "state_std", "action_mean", "action_std")}
    save_policy(tmp_path / "base", reference, stats)
    save_remac(tmp_path / "remac", module.peft, stats, tmp_path / "base", weights_fingerprint(reference.state_dict()),
               remac_cfg={"q_max": 4, "mask_embedding": True}, sampling_cfg={}, metrics={})
    with torch.no_grad():
        expected = sample(adapted_policy(module.peft).eval())
    loaded, _, _, _ = load_remac(tmp_path / "remac")
    merged = merge(loaded).eval()
    assert merged.config.mask_embedding and merged.net.mask_embed is not None
    assert (sample(merged) - expected).abs().max().item() <= 1e-5
    save_policy(tmp_path / "merged", merged, stats)
    again, _, _ = load_policy(tmp_path / "merged")
    assert torch.equal(sample(again), sample(merged))
    with pytest.raises(NotImplementedError, match="mask_embedding is not supported by the act"):
        RemacModule(tiny("act"), rcfg(mask_embedding=True), total_steps=1)
