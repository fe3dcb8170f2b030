"""``remac-ft kinetix ...``: the Kinetix commands that sit outside the recipe pipeline.

    remac-ft kinetix levels
    remac-ft kinetix train-expert level=NAME seed=S steps=N [out=DIR] [resume=true] [PPO keys]
    remac-ft kinetix demos level=NAME seeds=0,1 episodes=N out=DIR [min_solve_rate=0.65]

Keys are ``key=value``; an unknown key or a bad value is a configuration error (exit 2).
Experts default to ``runs/kinetix_experts/<level>/seed_<S>``, the directory the
``flow_kinetix_<level>`` recipes read them from.
"""

from __future__ import annotations

import dataclasses
import difflib
import time
from pathlib import Path

from remac_ft.config.loader import ConfigError
from remac_ft.kinetix.levels import DIFFERENCES, NOT_SHIPPED, RTC_LEVELS, LevelError, level_file

EXPERTS_ROOT = "runs/kinetix_experts"


def expert_dir(root: str | Path, level: str, seed: int) -> Path:
    return Path(root) / level / f"seed_{int(seed)}"


def _ppo_fields() -> dict:
    from remac_ft.kinetix.ppo import PPOConfig

    return {f.name: f.type for f in dataclasses.fields(PPOConfig)}


def _parse(args: list[str], allowed: dict[str, type], aliases: dict[str, str]) -> dict:
    out = {}
    for tok in args:
        if "=" not in tok:
            raise ConfigError(f"expected key=value, got '{tok}'")
        k, v = tok.split("=", 1)
        k = aliases.get(k.strip().lstrip("-"), k.strip().lstrip("-"))
        if k not in allowed:
            near = difflib.get_close_matches(k, list(allowed) + list(aliases), n=2)
            hint = f"; did you mean {', '.join(near)}?" if near else ""
            raise ConfigError(f"unknown key '{k}'{hint} (keys: {', '.join(sorted(allowed))})")
        t = allowed[k]
        t = {"int": int, "float": float, "str": str, "bool": bool}.get(t, t) if isinstance(t, str) else t
        try:
            if t is bool:
                if v.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError
                out[k] = v.lower() in ("true", "1", "yes")
            elif t is list:
                out[k] = [int(x) for x in v.split(",") if x.strip()]
            else:
                out[k] = t(v)
        except ValueError:
            raise ConfigError(f"{k} expects {getattr(t, '__name__', t)}, got {v!r}") from None
    return out


def _check_level(name: str | None) -> str:
    if not name:
        raise ConfigError("level=NAME is required (`remac-ft kinetix levels` lists them)")
    try:
        level_file(name)
    except LevelError as e:
        raise ConfigError(str(e)) from None
    return name


def cmd_levels(args: list[str]) -> int:
    if args:
        raise ConfigError(f"`remac-ft kinetix levels` takes no arguments, got {' '.join(args)}")
    print("RTC's twelve Kinetix levels and kinetix-env 3.0.2:")
    for name in RTC_LEVELS:
        if name in NOT_SHIPPED:
            print(f"  {name:<20} missing: {NOT_SHIPPED[name]}")
        else:
            print(f"  {name:<20} shipped ({level_file(name).relative_to(level_file(name).parents[2])}); "
                  f"differs from RTC's copy: {DIFFERENCES.get(name, 'no')}")
    return 0


def cmd_train_expert(args: list[str]) -> int:
    allowed = {**_ppo_fields(), "out": str, "resume": bool}
    kw = _parse(args, allowed, {"steps": "total_steps"})
    _check_level(kw.get("level"))
    out = kw.pop("out", None) or expert_dir(EXPERTS_ROOT, kw["level"], kw.get("seed", 0))
    resume = kw.pop("resume", False)
    from remac_ft.kinetix.ppo import ExpertError, PPOConfig, PPOTrainer

    try:
        cfg = PPOConfig(**kw)
        trainer = PPOTrainer(cfg, out, resume=resume)
    except ExpertError as e:
        raise ConfigError(str(e)) from None
    print(f"[remac-ft] PPO expert for {cfg.level} (seed {cfg.seed}): {cfg.num_updates} updates of "
          f"{cfg.steps_per_update} steps -> {out}")
    res = trainer.train()
    print(f"[remac-ft] done: {res['env_steps']:,} env steps, {res['wall_s']} s this run -> {out}")
    return 0


def cmd_demos(args: list[str]) -> int:
    allowed = {"level": str, "seeds": list, "episodes": int, "out": str, "seed": int, "noise_std": float,
               "min_solve_rate": float, "num_envs": int, "experts": str}
    kw = _parse(args, allowed, {})
    level = _check_level(kw.get("level"))
    if "out" not in kw or "episodes" not in kw:
        raise ConfigError("`remac-ft kinetix demos` needs episodes=N and out=DIR")
    root = kw.get("experts", EXPERTS_ROOT)
    seeds = kw.get("seeds") or [0, 1]
    from remac_ft.kinetix.demos import record_demos
    from remac_ft.kinetix.ppo import ExpertError

    t0 = time.time()
    try:
        m = record_demos(level, {s: expert_dir(root, level, s) for s in seeds}, kw["out"], kw["episodes"],
                         seed=kw.get("seed", 0), noise_std=kw.get("noise_std", 0.1),
                         min_solve_rate=kw.get("min_solve_rate", 0.65), num_envs=kw.get("num_envs", 32))
    except ExpertError as e:
        raise ValueError(str(e)) from None
    print(f"[remac-ft] {m['recorded_now']} episodes recorded ({m['solved_now']} solved) from "
          f"{len(m['checkpoints'])} checkpoints in {time.time() - t0:.1f} s -> {kw['out']}")
    return 0


COMMANDS = {"levels": cmd_levels, "train-expert": cmd_train_expert, "demos": cmd_demos}

HELP = """\
usage: remac-ft kinetix levels
       remac-ft kinetix train-expert level=NAME seed=S steps=N [out=DIR] [resume=true] [key=value ...]
       remac-ft kinetix demos level=NAME episodes=N out=DIR [seeds=0,1] [min_solve_rate=0.65]

Kinetix (needs `pip install -e ".[kinetix]"`): RTC's levels, PPO experts (RPO, as RTC)
and demonstrations from a mixture of experts.

train-expert keys (remac_ft.kinetix.ppo.PPOConfig): level, seed, steps (total env steps),
  num_envs=64, num_steps=64 (rollout length), num_minibatches=4, num_epochs=4,
  gamma=0.995, gae_lambda=0.9, clip_eps=0.2, v_coef=0.5, rpo_alpha=0.3, width=256,
  lr=3e-4, grad_clip=1.0, noise_std=0.1, ckpt_every=5 (updates); out=DIR
  (default runs/kinetix_experts/<level>/seed_<S>), resume=true continues a run exactly.

demos keys: level, episodes, out, seeds (expert seeds, default 0,1), seed (data seed),
  experts (root, default runs/kinetix_experts), min_solve_rate, noise_std, num_envs.

examples:
  remac-ft kinetix levels
  remac-ft kinetix train-expert level=h17_unicycle seed=0 steps=5000000
  remac-ft kinetix train-expert level=h17_unicycle seed=0 steps=10000000 resume=true
  remac-ft kinetix demos level=h17_unicycle seeds=0,1 episodes=500 out=data/kinetix_h17_unicycle_symbolic
"""
