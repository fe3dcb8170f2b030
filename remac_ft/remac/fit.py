"""`remac-ft fit`: dataset (if missing) -> base policy (if missing) -> REMAC finetuning ->
evaluation of the base (naive async) against REMAC, with a printed table."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import OmegaConf

from remac_ft.checkpoint import CONFIG_FILE
from remac_ft.remac.export import finetune_dir, save_remac
from remac_ft.remac.lora import trainable_fraction
from remac_ft.remac.module import RemacModule
from remac_ft.remac.plan import finetune_plan, is_trained
from remac_ft.training.common import Stopwatch, finetune_start, make_trainer, resolved, resume_path
from remac_ft.training.ema import EMA
from remac_ft.training.pretrain import make_datamodule, run_pretrain


class LoraRankCheck(L.Callback):
    """At the end of multi-process training, every rank must hold identical LoRA weights."""

    def on_train_end(self, trainer, module):
        flat = torch.cat([v.detach().double().flatten() for v in module.lora_state().values()])
        sums = torch.stack([flat.sum(), flat.pow(2).sum(), (flat * torch.arange(len(flat), dtype=torch.float64)).sum()])
        gathered = trainer.strategy.all_gather(sums)
        if gathered.dim() == 1:
            gathered = gathered[None]
        module.rank_checksums = gathered.tolist()
        if not torch.allclose(gathered, gathered[:1].expand_as(gathered), rtol=0, atol=0):
            raise RuntimeError(f"LoRA weights differ across ranks after training: {gathered.tolist()}")


def base_dir_of(cfg) -> Path:
    return Path(cfg.run_dir) / "base"


def run_finetune(cfg, base_dir: Path | None = None) -> Path:
    """REMAC-finetune the base at ``base_dir`` (default <run_dir>/base); writes <run_dir>/remac
    (``remac.method=ttrtc``: training-time RTC, <run_dir>/ttrtc)."""
    run_dir, base_dir, policy, stats, fingerprint = finetune_start(cfg, base_dir or base_dir_of(cfg))
    train_cfg = cfg.remac.train
    dm = make_datamodule(cfg, train_cfg, stats=stats, chunk_size=policy.chunk_size)
    module = RemacModule(policy, cfg.remac, num_steps=int(cfg.sampling.num_steps),
                         total_steps=int(train_cfg.max_steps), dataset_size=len(dm.train_set),
                         stats=stats)
    n_train, n_total = trainable_fraction(module.peft)
    method = str(cfg.remac.method)
    sub = finetune_dir(method)
    print(f"[remac-ft] {'REMAC' if method == 'remac' else method} finetune of {base_dir}: {n_train} trainable of {n_total} parameters "
          f"({100 * n_train / n_total:.2f}%), {train_cfg.max_steps} steps")
    ema = EMA(float(cfg.remac.ema)) if float(cfg.remac.ema) > 0 else None
    callbacks = [LoraRankCheck()] + ([] if ema is None else [ema])
    trainer, ckpt_dir = make_trainer(cfg, train_cfg, run_dir, sub, callbacks=callbacks,
                                     validates=dm.val_set is not None)
    with Stopwatch() as sw:
        trainer.fit(module, datamodule=dm, ckpt_path=resume_path(cfg, ckpt_dir), weights_only=True)
    out = run_dir / sub
    if ema is not None:  # the released code evaluates the EMA weights: they are what is saved
        ema.copy_to(module)
    if trainer.is_global_zero:
        steps = int(trainer.global_step)
        metrics = {
            "wall_time_s": round(sw.seconds, 1), "steps": steps,
            "samples_per_s": round(steps * int(train_cfg.batch_size) / max(sw.seconds, 1e-9), 1),
            "trainable_parameters": n_train, "total_parameters": n_total,
            "trainable_fraction": n_train / n_total,
            "rank_checksums": getattr(module, "rank_checksums", None),
            "world_size": int(trainer.world_size),
        }
        save_remac(out, module.peft, stats, base_dir, fingerprint,
                   remac_cfg={**OmegaConf.to_container(cfg.remac, resolve=True),
                              # the time the prefix rows carried (ttrtc implies "clean")
                              "prefix_time": getattr(policy.config, "prefix_time", "chunk")},
                   sampling_cfg=OmegaConf.to_container(cfg.sampling, resolve=True),
                   metrics=metrics, recipe=resolved(cfg), gate=module.gate)
        print(f"[remac-ft] {method} adapter written to {out} ({metrics['wall_time_s']} s)")
    return out


def train_finetune(cfg, base_dir: Path | None = None, skip_done: bool = False) -> list[Path]:
    """Train what ``remac.method`` / ``remac.a2c2`` ask for on the base at ``base_dir``
    (``remac_ft.remac.plan``); returns the directories written. ``skip_done``: a step whose
    output is complete is not trained again (the study engine: a head after its finetune)."""
    base = base_dir or base_dir_of(cfg)
    outs = []
    for step in finetune_plan(cfg):
        out = Path(cfg.run_dir) / step.out
        if skip_done and is_trained(out):
            print(f"[remac-ft] {out} is complete: not trained again")
        elif step.trainer == "a2c2":  # the correction head on the chunks of the policy `on`
            from remac_ft.a2c2.train import run_a2c2

            hc = cfg.copy()
            OmegaConf.set_struct(hc, False)
            hc.a2c2.on = step.on
            run_a2c2(hc)
        elif step.trainer == "vlash":  # VLASH's offset finetune (remac_ft.vlash)
            from remac_ft.vlash.train import run_vlash

            run_vlash(cfg, base)
        else:
            run_finetune(cfg, base)
        outs.append(out)
    return outs


def run_fit(cfg) -> dict:
    """The whole pipeline of a recipe, skipping the stages whose outputs exist."""
    run_dir = Path(cfg.run_dir)
    base = base_dir_of(cfg)
    if not (base / CONFIG_FILE).exists():
        print(f"[remac-ft] no base policy at {base}: pretraining it first")
        run_pretrain(cfg)
    if str(cfg.remac.preset) == "auto":  # choose among candidate finetunes (remac_ft.auto)
        from remac_ft.auto.run import run_auto

        return {"run_dir": str(run_dir), "select": run_auto(cfg)}
    outs = train_finetune(cfg, base)
    eval_methods = ["naive"] + [s.method for s in finetune_plan(cfg)]
    remac_dir = outs[0]
    result = {"run_dir": str(run_dir), "base": str(base), "remac": str(remac_dir)}
    if rank_zero_only.rank != 0:  # DDP: the other ranks re-run this script; only rank 0 evaluates
        return result
    if not bool(cfg.eval.get("after_fit", True)):  # eval.after_fit=false: the finetune only
        print("[remac-ft] eval.after_fit=false: not evaluated; written:\n"
              + "\n".join(f"  {k:6s} {result[k]}" for k in ("base", "remac")))
        return result
    from remac_ft.tasks import is_simulated

    if is_simulated(cfg.task.name):
        from remac_ft.execution.evaluate import run_eval as judge
        from remac_ft.execution.report import summary
    else:  # no simulator (task.name=dataset): the offline delay score on held-out episodes
        from remac_ft.execution.offline import run_score as judge, summary

    ecfg = cfg.copy()
    OmegaConf.set_struct(ecfg, False)
    ecfg.ckpt = str(run_dir)
    ecfg.eval.methods = eval_methods  # the harness names the methods alike
    ecfg.out = str(run_dir / ("eval_fit" if is_simulated(cfg.task.name) else "score_fit"))
    res = judge(ecfg)
    result["eval"] = str(ecfg.out)
    print("\n" + summary(res))
    print("written:\n" + "\n".join(f"  {k:6s} {result[k]}" for k in ("base", "remac", "eval")))
    return {**result, "results": res}
