"""What a finetune trains and writes, from ``remac.method`` and ``remac.a2c2``: one table that
``remac-ft fit`` follows to train and the study engine reads to decide a finetune is done
(without importing the trainers).

    remac.method=remac | ttrtc   RUN/remac | RUN/ttrtc       (+ RUN/a2c2/<method> with remac.a2c2=true)
    remac.method=vlash           RUN/vlash
    remac.method=a2c2            RUN/a2c2/<a2c2.on>          (the head only: no finetune of the policy)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from remac_ft.a2c2.store import METHOD_OF, head_dir
from remac_ft.checkpoint import CONFIG_FILE
from remac_ft.remac.export import finetune_dir

METHODS = ("remac", "ttrtc", "vlash", "a2c2")


@dataclass(frozen=True)
class Step:
    trainer: str  # "adapter" (remac / ttrtc), "vlash" or "a2c2" (the head)
    out: str  # the RUN subdirectory it writes
    method: str  # the eval method that runs what it wrote
    on: str = ""  # an a2c2 step: the policy whose chunks the head corrects


def finetune_plan(cfg) -> list[Step]:
    """The steps of the finetune ``cfg`` asks for, in the order they train."""
    method = str(cfg.remac.method)
    if method not in METHODS:
        raise ValueError(f"remac.method must be one of {', '.join(METHODS)}; got {method!r}")
    if method == "a2c2":
        on = str(cfg.a2c2.on)
        return [Step("a2c2", str(head_dir("", on)), METHOD_OF[on], on)]
    if method == "vlash":
        return [Step("vlash", finetune_dir("vlash"), "vlash")]
    steps = [Step("adapter", finetune_dir(method), method)]
    if bool(cfg.remac.get("a2c2", False)):  # the head on this finetune's chunks
        steps.append(Step("a2c2", str(head_dir("", method)), METHOD_OF[method], method))
    return steps


def finetune_outputs(cfg, run_dir: str | Path | None = None) -> list[Path]:
    """The directories the finetune writes (under ``run_dir``, default ``cfg.run_dir``)."""
    run = Path(cfg.run_dir if run_dir is None else run_dir)
    return [run / s.out for s in finetune_plan(cfg)]


def is_trained(path: Path) -> bool:
    """A finished output: its config.json is written last (atomically, with the weights)."""
    return (Path(path) / CONFIG_FILE).exists()
