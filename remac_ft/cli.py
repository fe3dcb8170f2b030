"""The ``remac-ft`` command line.

``remac-ft COMMAND [key=value ...]``; every command takes ``recipe=NAME`` and dotted
overrides (see ``remac_ft.config.loader`` for the merge order and the alias table).
Exit codes: 0 ok, 2 configuration or usage error, 1 other known errors (bad dataset,
bad checkpoint, ...). Known errors print ``error: <message>`` without a traceback;
``REMAC_FT_DEBUG=1`` prints the traceback too.

The training, merging and evaluation modules are imported inside their commands, so
``ls``, ``validate`` and ``--help`` stay fast.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

from remac_ft import __version__  # noqa: E402
from remac_ft.config.loader import (  # noqa: E402
    COMMAND_ALIASES,
    COMMON_ALIASES,
    SCHEMA_KEYS,
    SMOKE,
    EVAL_METHODS,
    ConfigError,
    _type_name,
    available_recipes,
    load_config,
    recipe_description,
    recipe_dirs,
    to_yaml,
)


class UsageError(ConfigError):
    """A command line that names no valid command (exit code 2)."""


class CommandError(ValueError):
    """A known failure of a command (exit code 1)."""


# ----------------------------------------------------------------------------- help texts

def _alias_table() -> str:
    rows = [(f"{a}=", k, "all commands") for a, k in COMMON_ALIASES.items()]
    for cmd, table in COMMAND_ALIASES.items():
        rows += [(f"{a}=", k, cmd) for a, k in table.items()]
    w = max(len(r[0]) for r in rows) + 2
    w2 = max(len(r[1]) for r in rows) + 2
    return "\n".join(f"  {a:<{w}}-> {k:<{w2}}({c})" for a, k, c in rows)


COMMON_KEYS = """\
common keys:
  recipe=NAME|FILE.yaml   start from recipes/NAME.yaml (`remac-ft ls` lists them)
  smoke=true              shrink everything to a minutes-long CPU run (outputs *_smoke)
  SECTION.KEY=VALUE       any schema key, e.g. pretrain.max_steps=100, eval.delays=0,2,4
                          (lists: comma-separated or [0,2,4]; null for an unset optional)
  policy.module=MOD|F.py  import the module that registers your own policy (installed
                          packages can declare it under the entry points "remac_ft.policies")"""

TOP_HELP = f"""\
usage: remac-ft COMMAND [key=value ...]
       remac-ft COMMAND --help

REMAC finetuning and asynchronous evaluation of action-chunking robot policies.

commands:
  ls              list the recipes
  validate        load and check a config, print it resolved (runs nothing)
  data generate   record scripted demonstrations into a dataset directory
  data info       describe a dataset directory (HDF5 episodes or a LeRobot v3 dataset)
  data export     write HDF5 episodes as a LeRobotDataset v3 directory
  pretrain        train the base policy of a recipe        -> RUN/base
  fit             pretrain if needed, REMAC-finetune, eval -> RUN/remac, RUN/eval_fit
  merge           fold the LoRA adapter into a plain checkpoint
  eval            evaluate execution methods under inference delay
  score           judge the methods offline on held-out recorded episodes (no simulator)
  serve           serve a policy over gRPC for a robot client (loopback by default)
  robot           run the simulated robot on wall-clock time against a policy server
  kinetix         Kinetix levels, PPO experts, demonstrations (`remac-ft kinetix --help`)
  study           run, resume or report a benchmark study (`remac-ft study --help`)

{COMMON_KEYS}

aliases:
{_alias_table()}

examples:
  remac-ft ls
  remac-ft validate recipe=act_transfer_cube smoke=true
  remac-ft data generate task=transfer_cube episodes=50 out=data/transfer_cube_state
  remac-ft fit recipe=act_transfer_cube
  remac-ft eval recipe=act_transfer_cube ckpt=runs/act_transfer_cube methods=naive,te,remac delays=0,4,8

Exit codes: 0 ok, 2 configuration/usage error, 1 other errors. REMAC_FT_DEBUG=1 shows tracebacks.
"""


def _sections() -> str:
    out = []
    for key, t in SCHEMA_KEYS.items():
        out.append(f"  {key:<34}{_type_name(t)}")
    return "\n".join(out)


HELP = {
    "ls": """\
usage: remac-ft ls

List the recipes found (name and one-line description), searched in $REMAC_FT_RECIPES,
./recipes and the package's recipes/ folder.

example:
  remac-ft ls
""",
    "validate": f"""\
usage: remac-ft validate [COMMAND] recipe=NAME [key=value ...]

Load the recipe with the overrides, run every check and print the resolved config as
YAML. Runs nothing. COMMAND (e.g. `eval`, `data generate`) picks that command's aliases.

{COMMON_KEYS}

aliases:
{_alias_table()}

smoke=true sets (before your overrides, which win):
""" + "\n".join(f"  {k}={v}" for k, v in SMOKE.items()) + """
  policy widths -> 32, layers -> 1 (fields the policy config has)
  data.dir -> data/<task>_<obs>_smoke, run_dir -> runs/<name>_smoke

every key:
""" + "{sections}" + """

examples:
  remac-ft validate recipe=act_transfer_cube
  remac-ft validate recipe=flow_transfer_cube smoke=true pretrain.max_steps=50
  remac-ft validate eval recipe=act_transfer_cube episodes=10 delays=0,4
""",
    "data generate": """\
usage: remac-ft data generate [recipe=NAME] task=NAME episodes=N out=DIR [key=value ...]

Roll out the scripted demonstrator, replay it in the joint-space task and keep the
successful episodes (ACT's HDF5 layout, one file each). Resumes an interrupted run.

main keys:
  task=transfer_cube|insertion|transfer_cube_moving   (task.name)
  episodes=N                     successful episodes to keep (data.episodes)
  out=DIR                        default data.dir = data/<task>_<obs>
  seed=N                         data seed (data.seed); env seeds are seed*100000 + k
  obs=state|state_noqvel|pixels  (task.obs)
  cameras=top,angle              (task.cameras; pixels only)
  image_size=120x160             (task.image_size)
  workers=N                      worker processes (data.workers)
  noise=X                        demonstrator xyz jitter (data.noise)
  strategies=ref,high            multimodal demonstrator: a strategy per episode, from its seed
                                 (data.strategies; remac_ft/variants/catalog.py lists them)
  data.action_noise_std=X        Gaussian noise on executed joint actions (rad; gripper 0-1 units)
  task.episode_len=400

examples:
  remac-ft data generate task=transfer_cube episodes=50 out=data/transfer_cube_state seed=0
  remac-ft data generate task=transfer_cube obs=pixels cameras=top image_size=120x160 episodes=50
  remac-ft data generate recipe=act_insertion
  remac-ft data generate task=transfer_cube_moving strategies=ref,high,near data.action_noise_std=0.02
""",
    "data info": """\
usage: remac-ft data info path=DIR
       remac-ft data info recipe=NAME

Print the episodes of a dataset directory: count, lengths, array shapes, attributes
and the generation manifest (tried / kept / scripted successes; for Kinetix demos the
episodes, all kept, and how many are solved); for a LeRobot v3
dataset its info.json features. Then the statistics the recipe would train with: the
episode split and the training split's normalization (with sha256 digests to compare
two directories, e.g. HDF5 and its LeRobot export).

main keys:
  path=DIR          the dataset directory (data.dir); default from the recipe
  format=auto|hdf5|lerobot   (data.format; auto: LeRobot when DIR/meta/info.json exists)
  obs=state|state_noqvel|pixels   which state layout the statistics are of (task.obs)

examples:
  remac-ft data info path=data/transfer_cube_state
  remac-ft data info recipe=flow_transfer_cube path=data/transfer_cube_lerobot
""",
    "data export": """\
usage: remac-ft data export format=lerobot path=SRC out=DST [fps=N]

Write the HDF5 episodes of SRC as a LeRobotDataset v3 directory DST (meta/info.json,
meta/stats.json, meta/tasks.parquet, meta/episodes/, data/chunk-000/file-000.parquet and
videos/observation.images.<camera>/chunk-000/file-000.mp4 for pixel episodes) that
LeRobotDataset(repo_id, root=DST) opens. Features: observation.state (qpos),
observation.velocity (qvel), observation.environment_state (object pose), action,
next.reward. Written to a temporary directory and renamed at the end.

main keys:
  format=lerobot    (data.format) the target format
  path=SRC          the HDF5 dataset directory (data.dir); default from the recipe
  out=DST           the new dataset's directory (must not exist or be empty)
  fps=N             (data.fps) default: 1/dt of the episodes (50 for the ALOHA sim)

examples:
  remac-ft data export format=lerobot path=data/transfer_cube_state out=data/transfer_cube_lerobot
  remac-ft pretrain recipe=flow_transfer_cube data.dir=data/transfer_cube_lerobot
""",
    "pretrain": f"""\
usage: remac-ft pretrain recipe=NAME [key=value ...]

Train the base policy on the recipe's dataset (generated first when missing) and write
RUN/base (run_dir default runs/<recipe name>).

main keys:
  pretrain.max_steps, pretrain.batch_size, pretrain.val_every, pretrain.optim.lr
  trainer.accelerator=cpu|gpu|auto, trainer.devices, trainer.strategy, trainer.num_nodes
  policy.chunk_size, policy.*    (checked by the policy's config class)
  run_dir=DIR, seed=N, resume=true, logger=csv|wandb|none

{COMMON_KEYS}

examples:
  remac-ft pretrain recipe=act_transfer_cube
  remac-ft pretrain recipe=flow_transfer_cube smoke=true
  remac-ft pretrain recipe=flow_transfer_cube_pixels trainer.devices=2 trainer.strategy=ddp
""",
    "fit": f"""\
usage: remac-ft fit recipe=NAME [key=value ...]

The recipe's pipeline: pretrain the base if RUN/base is missing, REMAC-finetune it with
LoRA (RUN/remac), then evaluate naive vs remac (RUN/eval_fit).

main keys:
  remac.lora_rank, remac.q_min, remac.q_max, remac.sigma_schedule, remac.prefix_input
  remac.prefix_mask, remac.curriculum, remac.delta_loss  (all false = the +LoRA baseline)
  remac.train.max_steps, remac.train.batch_size, remac.train.optim.lr
  sampling.num_steps, sampling.init=prefix|noise
  remac.method=remac|ttrtc  (ttrtc: training-time RTC -> RUN/ttrtc, evaluated as `ttrtc`)
  remac.method=a2c2         (A2C2's correction head on the a2c2.on=base|remac|ttrtc policy's chunks
                             -> RUN/a2c2/<on>, evaluated as `a2c2`, `remac+a2c2`, `ttrtc+a2c2`)
  remac.method=vlash        (VLASH's offset finetune, ALOHA -> RUN/vlash, evaluated as `vlash`)
  remac.preset=paper|best   (fills the keys you leave unset; paper = the paper's method)
  remac.preset=auto         (train every candidate of auto.finetunes, with and without the A2C2
                             head, choose on validation seeds -> RUN/select.json)
  remac.prefix_time=chunk|clean  (clean: held prefix rows carry tau = 1; flow, diffusion)
  eval.after_fit=false      (train only: skip the naive vs finetune evaluation)

{COMMON_KEYS}

examples:
  remac-ft fit recipe=act_transfer_cube
  remac-ft fit recipe=flow_transfer_cube smoke=true
  remac-ft fit recipe=flow_transfer_cube remac.curriculum=false run_dir=runs/flow_no_curriculum
  remac-ft fit recipe=flow_transfer_cube remac.method=ttrtc
  remac-ft fit recipe=flow_transfer_cube_dyn remac.method=a2c2 a2c2.on=remac
  remac-ft fit recipe=flow_transfer_cube_dyn remac.preset=auto
""",
    "merge": """\
usage: remac-ft merge ckpt=RUN [out=DIR]

Fold the LoRA adapter of RUN (or RUN/remac, else RUN/ttrtc) into the base weights and
write a plain checkpoint of the original policy class (default RUN/merged; for
ckpt=RUN/ttrtc, RUN/merged_ttrtc); checks the outputs match.

main keys:
  ckpt=RUN     a run directory holding remac/ (or the adapter directory itself)
  out=DIR      where the merged checkpoint goes

examples:
  remac-ft merge ckpt=runs/act_transfer_cube
  remac-ft merge ckpt=runs/act_transfer_cube out=exports/act_tc_merged
""",
    "eval": f"""\
usage: remac-ft eval ckpt=RUN [recipe=NAME] [key=value ...]

Run the asynchronous execution protocol for every (method, d, h) and write success
rates (95% Wilson intervals), returns and smoothness. Without recipe=, starts from the
recipe saved in RUN.

main keys:
  ckpt=RUN                      run directory (base/, remac/, merged/) or checkpoint
  methods=naive,te,remac        (eval.methods: {', '.join(EVAL_METHODS)})
  delays=0,2,4                  (eval.delays)
  horizons=all|12               (eval.horizons; all = every valid h, invalid pairs listed)
  delay_model=fixed|noisy|spiky|window_max|replay
  trace=FILE                    (eval.trace) replay: the delays a `remac-ft robot out=FILE` run measured
  episodes=N                    (eval.episodes)   seed=N (eval.seed)
  eval.num_envs, workers=N (eval.workers), eval.action_noise_std, eval.displace_prob
  out=DIR                       results directory

{COMMON_KEYS}

examples:
  remac-ft eval ckpt=runs/act_transfer_cube methods=naive,te,remac delays=0,4,8 horizons=12
  remac-ft eval recipe=flow_transfer_cube ckpt=runs/flow_transfer_cube methods=naive,rtc,remac
  remac-ft eval ckpt=runs/act_transfer_cube smoke=true
""",
}
HELP["score"] = f"""\
usage: remac-ft score ckpt=RUN [key=value ...]

The delay protocol without a simulator: along the held-out episodes of the run's dataset
(the validation split), query every h steps with the recorded actions t..t+d-1 as the
executed prefix and score each chunk's rows >= d against the recorded actions: l1 (in
action-std units), the jump at the switch and the spread over sampling noise, for every
(method, d, h). Writes results.json, results.md, results.png (default RUN/score).

main keys:
  ckpt=RUN                      run directory (base/, remac/, ttrtc/) or checkpoint
  methods=naive,rtc,remac,te    (eval.methods: {', '.join(EVAL_METHODS)}; sync and the A2C2 methods have no offline form)
  delays=0,2,4  horizons=all|8  (eval.delays, eval.horizons)
  samples=N                     samples per query for the spread (eval.offline_samples, default 4)
  data.dir=DIR                  score on another recording of the same robot (same data.keys)
  out=DIR                       results directory

examples:
  remac-ft score ckpt=runs/flow_dataset methods=naive,rtc,remac delays=0,2,4 horizons=8
"""
HELP["validate"] = HELP["validate"].replace("{sections}", _sections())
from remac_ft.deploy.cli import ROBOT_HELP, SERVE_HELP  # noqa: E402  (text only: no grpc import)

HELP["serve"], HELP["robot"] = SERVE_HELP, ROBOT_HELP

COMMANDS = ("ls", "validate", "data generate", "data info", "data export", "pretrain", "fit", "merge", "eval",
            "score", "serve", "robot")


# ----------------------------------------------------------------------------- commands

def _lazy(module: str, name: str):
    """Import ``module.name``; a module not written yet is a known error, not a traceback."""
    import importlib

    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name and (module == e.name or module.startswith(e.name + ".")):
            raise CommandError(f"{module} is not available in this installation ({e})") from e
        raise
    return getattr(mod, name)


def cmd_ls(args: list[str]) -> int:
    if args:
        raise UsageError(f"`remac-ft ls` takes no arguments, got {' '.join(args)}")
    recipes = available_recipes()
    if not recipes:
        print(f"no recipes found (searched {', '.join(str(d) for d in recipe_dirs())})", file=sys.stderr)
        return 0
    w = max(len(n) for n in recipes) + 2
    for name, path in recipes.items():
        print(f"{name:<{w}}{recipe_description(path)}")
    return 0


def cmd_validate(args: list[str]) -> int:
    command = None
    for cmd in COMMANDS:  # `validate eval recipe=...`: that command's aliases
        words = cmd.split()
        if args[: len(words)] == words:
            command, args = cmd, args[len(words):]
            break
    cfg = load_config(args, command=command)
    sys.stdout.write(to_yaml(cfg))
    print(f"# ok: {cfg.name}", file=sys.stderr)
    return 0


def cmd_data_generate(args: list[str]) -> int:
    cfg = load_config(args, command="data generate")
    from remac_ft.data.generate import GenerateSpec, generate

    spec = GenerateSpec.from_config(cfg)
    out = Path(cfg.out or cfg.data.dir)
    t0 = time.time()
    try:
        m = generate(spec, out, progress=sys.stderr.isatty())
    except RuntimeError as e:  # too few scripted successes: a known outcome
        raise CommandError(str(e)) from e
    wall = time.time() - t0
    tried, kept = len(m["tried"]), len(m["kept"])
    print(f"{spec.task} ({spec.obs_mode}): kept {kept} of {tried} tried episodes "
          f"({len(m.get('scripted_success', []))} scripted successes) in {wall:.1f} s -> {out}")
    return 0


def _asked_about_a_recipe(args: list[str]) -> bool:
    """Whether `data info` was asked about a recipe or task (then a misfit is an error)."""
    keys = ("recipe=", "task=", "obs=", "task.name=", "task.obs=", "data.keys.", "cameras=", "task.cameras=")
    return any(a.startswith(keys) for a in args)


def cmd_data_info(args: list[str]) -> int:
    """Exit 0 when the dataset is sound and fits the recipe asked about; 1 when it is corrupt,
    or does not fit the recipe or task named on the command line."""
    cfg = load_config(args, command="data info")
    from remac_ft.data.dataset import dataset_format, split_episodes, warn_empty_validation

    d = Path(cfg.data.dir)
    if dataset_format(d, str(cfg.data.format)) == "lerobot":
        _info_lerobot(d)  # also every numeric feature's integrity: a corrupt dataset raises (exit 1)
        attrs = {}
    else:
        attrs = _info_hdf5(d)
    from remac_ft.data.episodes import DatasetError
    from remac_ft.data.summary import format_statistics, split_statistics
    from remac_ft.tasks import task_kind

    try:
        eps, _ = task_kind(cfg.task.name).load(cfg, d, tuple(cfg.task.cameras), tuple(cfg.task.image_size),
                                               load_images=False)
        s = split_statistics(d, cfg.task.obs, str(cfg.data.format), cfg.task.name, float(cfg.data.val_fraction),
                             int(cfg.data.split_seed), tuple(cfg.task.cameras), episodes=eps)
    except DatasetError as e:
        if _asked_about_a_recipe(args):
            raise DatasetError(f"the dataset does not fit task={cfg.task.name} obs={cfg.task.obs} ({e})"
                               + _recorded_task_hint(attrs, cfg)) from None
        print(f"statistics: not available for task={cfg.task.name} obs={cfg.task.obs} ({e})" + _recorded_task_hint(attrs, cfg)
              + "; another robot's dataset: recipe=flow_dataset (task.name=dataset) reads any layout")
        return 0
    print(format_statistics(s, cfg.task.obs, float(cfg.data.val_fraction), int(cfg.data.split_seed)))
    _, val = split_episodes(s["episodes"], float(cfg.data.val_fraction), int(cfg.data.split_seed))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        warn_empty_validation(d, s["episodes"], float(cfg.data.val_fraction), val)
    return 0


def _recorded_task_hint(attrs: dict, cfg) -> str:
    """Where the episodes record another task than the one asked for, how to ask for theirs."""
    task, obs = attrs.get("task"), attrs.get("obs_mode")
    if task is None or str(task) == cfg.task.name:
        return ""
    obs_key = f" task.obs={obs}" if obs is not None else ""
    return f"; its episodes record task={task}: pass task.name={task}{obs_key} (or that task's recipe=)"


def _info_lerobot(d: Path) -> None:
    from remac_ft.data.lerobot.reader import read_episode_table, read_info

    info = read_info(d)
    eps = read_episode_table(d)
    lengths = [int(n) for n in eps["length"]]
    print(f"dataset:   {d} (LeRobotDataset {info['codebase_version']}, robot_type {info.get('robot_type')}, "
          f"{info['fps']} fps)")
    print(f"episodes:  {len(lengths)}")
    print(f"lengths:   min {min(lengths)}, mean {sum(lengths) / len(lengths):.1f}, max {max(lengths)} "
          f"(total {sum(lengths)} steps)")
    print("features:")
    for k, f in info["features"].items():
        print(f"  {k:<34}{f.get('dtype')} {list(f.get('shape', []))}")
    tasks = sorted({t for ts in eps.get("tasks", []) for t in (ts or [])})
    if tasks:
        print("tasks:     " + "; ".join(tasks))
    from remac_ft.data.lerobot.reader import check_integrity

    checked = check_integrity(d, info)
    print(f"integrity: ok ({sum(lengths)} frames; finite, in range, fixed row lengths, indices and declared "
          f"videos checked for {', '.join(checked) or 'no numeric feature'})")


def _info_hdf5(d: Path) -> dict:
    """Prints the episodes' summary; returns the first episode's attributes."""
    import json

    import numpy as np

    from remac_ft.data.episodes import episode_files, read_episode

    files = episode_files(d)
    eps = [read_episode(f, load_images=False) for f in files]
    lengths = [len(ep) for ep in eps]
    strategies = [str(ep.attrs["strategy"]) for ep in eps if "strategy" in ep.attrs]
    first = read_episode(files[0])
    print(f"dataset:   {d}")
    print(f"episodes:  {len(files)}")
    print(f"lengths:   min {min(lengths)}, mean {np.mean(lengths):.1f}, max {max(lengths)} "
          f"(total {sum(lengths)} steps)")
    print(f"shapes ({files[0].name}):")
    print(f"  action      {first.action.shape} {first.action.dtype}")
    print(f"  qpos        {first.qpos.shape}")
    print(f"  qvel        {first.qvel.shape}")
    if first.env_state is not None:
        print(f"  env_state   {first.env_state.shape}")
    for cam, arr in first.images.items():
        print(f"  images/{cam:<4} {arr.shape} {arr.dtype}")
    if first.attrs:
        print("attributes: " + ", ".join(f"{k}={v}" for k, v in sorted(first.attrs.items())))
    if strategies:  # multimodal demonstrations (remac_ft.variants): episodes per strategy
        counts = {k: strategies.count(k) for k in sorted(set(strategies))}
        print("strategies: " + ", ".join(f"{k} {n}" for k, n in counts.items()))
    from remac_ft.data.summary import manifest_summary

    mpath = d / "manifest.json"
    print(manifest_summary(json.loads(mpath.read_text()) if mpath.exists() else None, [ep.attrs for ep in eps]))
    return first.attrs


def cmd_data_export(args: list[str]) -> int:
    cfg = load_config(args, command="data export")
    fmt = str(cfg.data.format)
    if fmt == "hdf5":
        raise UsageError("`data export` writes format=lerobot (its source is HDF5 episodes); got format=hdf5")
    if not cfg.out:
        raise UsageError("`remac-ft data export` needs out=DIR, the new dataset's directory "
                         "(see `remac-ft data export --help`)")
    from remac_ft.data.lerobot import is_lerobot_root
    from remac_ft.data.lerobot.writer import export_lerobot

    src = Path(cfg.data.dir)
    if is_lerobot_root(src):
        raise UsageError(f"{src} is already a LeRobot dataset; path= names the HDF5 episodes to export")
    t0 = time.time()
    info = export_lerobot(src, Path(cfg.out), fps=cfg.data.fps)
    cams = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    print(f"exported {info['total_episodes']} episodes ({info['total_frames']} frames, {info['fps']} fps"
          f"{', videos ' + ', '.join(cams) if cams else ''}) in {time.time() - t0:.1f} s -> {cfg.out}")
    return 0


def _run(module: str, fn: str, command: str, require_ckpt: bool = False):
    def cmd(args: list[str]) -> int:
        cfg = load_config(args, command=command)
        if require_ckpt and not cfg.ckpt:
            raise UsageError(f"`remac-ft {command}` needs ckpt=RUN (see `remac-ft {command} --help`)")
        result = _lazy(module, fn)(cfg)
        if isinstance(result, (str, Path)):
            print(result)
        return result if isinstance(result, int) and not isinstance(result, bool) else 0
    return cmd


HANDLERS = {
    "ls": cmd_ls,
    "validate": cmd_validate,
    "data generate": cmd_data_generate,
    "data info": cmd_data_info,
    "data export": cmd_data_export,
    "pretrain": _run("remac_ft.training.pretrain", "run_pretrain", "pretrain"),
    "fit": _run("remac_ft.remac.fit", "run_fit", "fit"),
    "merge": _run("remac_ft.remac.merge", "run_merge", "merge", require_ckpt=True),
    "eval": _run("remac_ft.execution.evaluate", "run_eval", "eval", require_ckpt=True),
    "score": _run("remac_ft.execution.offline", "run_score", "score", require_ckpt=True),
    # networked inference: their own key=value keys (remac_ft.deploy.cli), not a recipe
    "serve": lambda args: _lazy("remac_ft.deploy.cli", "cmd_serve")(args),
    "robot": lambda args: _lazy("remac_ft.deploy.cli", "cmd_robot")(args),
}


# ----------------------------------------------------------------------------- entry point

def _split_command(argv: list[str]) -> tuple[str, list[str]]:
    if argv[0] == "data":
        if len(argv) < 2 or argv[1] in ("-h", "--help"):
            return "data", argv[1:]
        cmd = f"data {argv[1]}"
        if cmd not in HANDLERS:
            raise UsageError(f"unknown data command '{argv[1]}'; use `data generate`, `data info` or `data export`")
        return cmd, argv[2:]
    if argv[0] not in HANDLERS:
        import difflib

        near = difflib.get_close_matches(argv[0], [c.split()[0] for c in COMMANDS], n=1)
        hint = f"; did you mean {near[0]}?" if near else ""
        raise UsageError(f"unknown command '{argv[0]}'{hint} (commands: {', '.join(COMMANDS)})")
    return argv[0], argv[1:]


def _kinetix(argv: list[str]) -> int:
    """``remac-ft kinetix SUB ...`` (remac_ft.kinetix.cli; JAX is imported only there)."""
    from remac_ft.kinetix.cli import COMMANDS as KX, HELP as KX_HELP

    if not argv or argv[0] in ("-h", "--help") or any(a in ("-h", "--help") for a in argv[1:]):
        sys.stdout.write(KX_HELP)
        return 0 if argv else 2
    if argv[0] not in KX:
        raise UsageError(f"unknown kinetix command '{argv[0]}' (use {', '.join(KX)})")
    return KX[argv[0]](argv[1:])


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("REMAC_FT_DEBUG", "") not in ("", "0")
    if not argv:
        sys.stderr.write(TOP_HELP)
        return 2
    if argv[0] in ("-h", "--help", "help"):
        rest = argv[1:]
        if not rest:
            sys.stdout.write(TOP_HELP)
            return 0
        argv = rest + ["--help"]
    if argv[0] in ("-V", "--version"):
        print(f"remac-ft {__version__}")
        return 0
    try:
        if argv[0] == "kinetix":
            return _kinetix(argv[1:])
        if argv[0] == "study":  # remac_ft.studies: benchmark studies as data
            return _lazy("remac_ft.studies.cli", "main")(argv[1:])
        command, args = _split_command(argv)
        if command == "data":
            sys.stdout.write(HELP["data generate"] + "\n" + HELP["data info"] + "\n" + HELP["data export"])
            return 0 if args else 2
        if any(a in ("-h", "--help") for a in args):
            sys.stdout.write(HELP[command])
            return 0
        return HANDLERS[command](args)
    except ConfigError as e:
        if debug:
            traceback.print_exc()
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:  # DatasetError, CheckpointError, CommandError, ...
        if debug:
            traceback.print_exc()
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
