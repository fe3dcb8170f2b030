"""Your own chunking policy through the whole pipeline, from Python.

    python examples/custom_policy.py --smoke      # ~1 min on 2 CPU cores: toy sizes
    python examples/custom_policy.py              # 50 demonstrations, a real comparison

Steps: scripted demonstrations -> a data module -> pretrain the policy below ->
REMAC-finetune it with LoRA -> merge the adapter into plain weights -> evaluate naive
async (the base) against REMAC (the merged policy, executed prefix held) under delay.

The same file is a policy plugin for the CLI: importing it registers ``mlp_chunk``, so

    remac-ft fit recipe=flow_transfer_cube policy=mlp_chunk \
        policy.module=examples/custom_policy.py run_dir=runs/mlp_chunk_tc

runs the pipeline with it (see the README, "Your own policy").
"""

from __future__ import annotations

import argparse
import copy
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from remac_ft.policies import ChunkPolicy, PolicyConfig, TrainTerms, check_method, delay_mask, register_policy


# --- 1. the policy: a config dataclass and a ChunkPolicy subclass ------------------------

@dataclass
class MLPChunkConfig(PolicyConfig):
    chunk_size: int = 16
    hidden_dim: int = 256


@register_policy
class MLPChunkPolicy(ChunkPolicy):
    """An MLP from (state, the known prefix of the chunk, its mask) to a whole chunk.

    Deterministic, like ACT. The prefix input is what REMAC teaches it to use: in
    pretraining it is always empty; in REMAC finetuning (``delay`` given) the first d rows
    of ``clean`` are filled in; at inference "hold" fills in the executed prefix."""

    policy_type = "mlp_chunk"
    config_class = MLPChunkConfig
    stochastic = False  # BID needs a stochastic policy; eval lists it as not applicable

    def __init__(self, config: MLPChunkConfig, shape_meta):
        super().__init__(config, shape_meta)
        P, A, H = config.chunk_size, shape_meta.action_dim, config.hidden_dim
        self.body = nn.Sequential(nn.Linear(shape_meta.state_dim + P * (A + 1), H), nn.ReLU(),
                                  nn.Linear(H, H), nn.ReLU())
        self.head = nn.Linear(H, P * A)
        # The prefix and mask inputs start at zero weight. Pretraining never feeds them (no
        # gradient), so the base ignores a prefix exactly and REMAC's LoRA learns its use from
        # zero; random weights there would add noise the base never learnt to cancel.
        with torch.no_grad():
            self.body[0].weight[:, shape_meta.state_dim:] = 0.0

    def _chunk(self, state, prefix=None, delay=0):
        B, P, A = state.shape[0], self.chunk_size, self.action_dim
        if prefix is None:
            known = state.new_zeros(B, P)
            prefix = state.new_zeros(B, P, A)
        else:
            known = 1.0 - delay_mask(delay, P, B, device=state.device)  # 1 on the rows < d
        x = torch.cat([state, (prefix * known[..., None]).flatten(1), known], dim=1)
        return self.head(self.body(x)).view(B, P, A)

    def training_terms(self, obs, actions, *, clean=None, delay=None, prefix_input="clean", noise=None):
        # per-timestep terms; REMAC applies its prefix mask and compares with the frozen base
        prefix = None if delay is None else (actions if clean is None else clean)
        pred = self._chunk(obs["state"], prefix, delay if delay is not None else 0)
        return TrainTerms(pred=pred, target=actions, norm="l1", extra=None, noise={}, logs={})

    def predict_chunk(self, obs, prefix=None, delay=0, *, method="hold", **kw):
        check_method(self, method)  # "none" (naive) | "hold" (REMAC)
        if prefix is None or method == "none":
            return self._chunk(obs["state"])
        out = self._chunk(obs["state"], prefix, delay)
        keep = delay_mask(delay, self.chunk_size, out.shape[0], device=out.device)[..., None] > 0
        return torch.where(keep, out, prefix)  # the executed rows stay exactly the prefix

    def default_lora_targets(self):
        return ["body.0", "body.2", "head"]  # nn.Linear names (never nn.MultiheadAttention)


# --- 2. the pipeline ---------------------------------------------------------------------

def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--smoke", action="store_true", help="toy sizes: a minute on 2 CPU cores")
    ap.add_argument("--data", default=None, help="dataset directory (generated when short)")
    ap.add_argument("--out", default=None, help="where the evaluation results go")
    ap.add_argument("--workers", type=int, default=2, help="processes for generation and eval")
    ap.add_argument("--no-anneal", action="store_true",
                    help="remac.anneal_delays=false: d ~ U{0..q_max} from the start (not the paper's)")
    args = ap.parse_args(argv)

    import lightning as L

    from remac_ft.checkpoint import save_policy
    from remac_ft.config.loader import load_config
    from remac_ft.config.schema import OptimConfig, RemacConfig, TrainConfig
    from remac_ft.data.dataset import ChunkDataModule, batch_obs
    from remac_ft.data.generate import GenerateSpec, generate
    from remac_ft.execution.evaluate import run_eval
    from remac_ft.execution.report import summary
    from remac_ft.remac.lora import merge
    from remac_ft.remac.module import RemacModule
    from remac_ft.runs import LoadedRun
    from remac_ft.training.module import PolicyTrainingModule

    s = args.smoke
    episodes, pre_steps, remac_steps = (2, 20, 10) if s else (50, 5000, 1500)
    data = Path(args.data or ("data/transfer_cube_state_smoke" if s else "data/transfer_cube_state"))
    out = Path(args.out or ("runs/example_custom_policy" + ("_smoke" if s else "")))
    L.seed_everything(0, verbose=False)

    # demonstrations (ACT's HDF5 layout); a rerun resumes, an existing dataset is reused
    generate(GenerateSpec(task="transfer_cube", episodes=episodes, seed=0, workers=args.workers), data,
             progress=False)
    dm = ChunkDataModule(data, "state", chunk_size=16, batch_size=16 if s else 64, seed=0)
    policy = MLPChunkPolicy(MLPChunkConfig(chunk_size=16, hidden_dim=32 if s else 256), dm.shape_meta)

    def trainer(steps):  # plain Lightning; the CLI adds checkpoints, logs and resume
        return L.Trainer(max_steps=steps, max_epochs=-1, accelerator="cpu", logger=False,
                         enable_checkpointing=False, enable_model_summary=False, enable_progress_bar=False,
                         limit_val_batches=0, num_sanity_val_steps=0)

    # pretrain: the policy's own loss (training_terms with no delay)
    pre_cfg = TrainConfig(max_steps=pre_steps, optim=OptimConfig(lr=1e-3, warmup_steps=min(100, pre_steps)))
    trainer(pre_steps).fit(PolicyTrainingModule(policy, pre_cfg, pre_steps), datamodule=dm)
    base = policy.eval()

    # REMAC: LoRA on a copy (peft adapts the module in place), masked + delta losses
    remac_cfg = RemacConfig(q_max=4, anneal_delays=not args.no_anneal, train=TrainConfig(
        max_steps=remac_steps, optim=OptimConfig(lr=5e-4, warmup_steps=min(100, remac_steps))))
    module = RemacModule(copy.deepcopy(base).train(), remac_cfg, total_steps=remac_steps,
                         dataset_size=len(dm.train_set))
    trainer(remac_steps).fit(module, datamodule=dm)  # only the LoRA parameters train

    # merge: fold LoRA into the weights -> a plain MLPChunkPolicy, and check it is the same
    batch = next(iter(dm.train_dataloader()))
    module.policy.eval()
    with torch.no_grad():
        adapted = module.policy.predict_chunk(batch_obs(batch), None, 0, method="none")
        merged = merge(module.peft).eval()
        gap = (merged.predict_chunk(batch_obs(batch), None, 0, method="none") - adapted).abs().max().item()
    print(f"merged {type(merged).__name__} vs adapted: max |diff| = {gap:.1e}")
    assert gap < 1e-4, gap
    for name, p in (("base", base), ("merged", merged)):  # plain checkpoints: load_policy reads them
        save_policy(out / name, p, dm.stats)

    # evaluate: the harness's async protocol, every method on the same seeds
    cfg = load_config(["policy=mlp_chunk", "policy.chunk_size=16", "eval.methods=naive,remac",
                       "eval.delays=" + ("2" if s else "0,2,4"), "eval.horizons=8",
                       f"eval.episodes={2 if s else 50}", f"eval.num_envs={2 if s else 25}",
                       f"eval.workers={0 if s else args.workers}", f"task.episode_len={100 if s else 400}",
                       f"out={out / 'eval'}"], command="eval")
    run = LoadedRun(path=out, base=(base, dm.stats), remac=(merged, dm.stats), q_max=remac_cfg.q_max,
                    task={"name": "transfer_cube", "obs": "state"}, data_seeds=dm.data_seeds)
    res = run_eval(cfg, run=run)
    print(summary(res))
    return res


if __name__ == "__main__":
    main()
