"""The candidates ``remac.preset=auto`` chooses among, and the rule that chooses.

A *finetune* is a way to make a policy from the base (or none: ``base``); every finetune
is a candidate twice, without and with the A2C2 correction head trained on its chunks
(``auto.heads=false``: without only). The list is data: ``auto.finetunes`` picks from
``FINETUNES`` by name. A finetune that names a preset this remac-ft does not have
(``official`` before it lands) is a configuration error naming the fix.

Rule (``choose``): a candidate is *eligible* when its success rate is never more than
``auto.tolerance`` (0.02) below naive's at any d of the recipe's cells; among the eligible
the winner has the highest mean success over the delays (each delay's success is the mean
over its valid h, as every table of the harness reports it); ties go to the earlier
candidate of the list (the list runs from cheapest to dearest). ``naive`` (the base,
unchanged) is always a candidate and always eligible, so the rule never returns a policy that
loses to doing nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Finetune:
    name: str
    method: str | None  # remac.method (None: the base, no finetune)
    preset: str | None = None  # remac.preset it resolves with
    keys: dict = field(default_factory=dict)  # keys on top of the preset
    note: str = ""
    eval_keys: dict = field(default_factory=dict)  # how its method is run (validation and test)

    @property
    def role(self) -> str:
        """The run role its policy loads as (what its eval method and its head run on)."""
        return {None: "base", "remac": "remac", "ttrtc": "ttrtc", "vlash": "vlash"}[self.method]


FINETUNES: dict[str, Finetune] = {f.name: f for f in (
    Finetune("base", None, note="the base unchanged (naive async)"),
    Finetune("lora", "remac", "paper", {"remac.prefix_mask": False, "remac.curriculum": False,
                                        "remac.delta_loss": False},
             note="+LoRA: a plain LoRA finetune, sampled with the executed prefix held"),
    Finetune("ttrtc", "ttrtc", "paper", note="training-time RTC (flow and diffusion only)"),
    Finetune("paper", "remac", "paper", note="the paper's REMAC"),
    Finetune("best", "remac", "best", note="remac-ft's tuned REMAC preset"),
    Finetune("official", "remac", "official", note="the official REMAC code's settings"),
    # VLASH's offset finetune, its queries below d = 2 answered by the base (eval.vlash_from;
    # ALOHA-like policies whose actions are joint targets; docs/design.md)
    Finetune("vlash_gated", "vlash", "paper", eval_keys={"eval.vlash_from": 2},
             note="VLASH's offset finetune gated on the delay (the base below d = 2)"),
)}
DEFAULT_FINETUNES = ("base", "lora", "ttrtc", "paper", "best", "official", "vlash_gated")

#: role -> (eval method without the head, with it); VLASH has no head stack
EVAL_METHODS = {"base": ("naive", "a2c2"), "remac": ("remac", "remac+a2c2"), "ttrtc": ("ttrtc", "ttrtc+a2c2"),
                "vlash": ("vlash",)}


def candidate_name(finetune: str, head: bool) -> str:
    if finetune == "base":
        return "a2c2" if head else "naive"
    return f"{finetune}+a2c2" if head else finetune


def check_finetunes(names, presets) -> list[Finetune]:
    """The finetunes ``auto.finetunes`` names, each with a preset that exists."""
    out = []
    for n in names:
        if n not in FINETUNES:
            raise ValueError(f"auto.finetunes: unknown finetune {n!r}; valid: {', '.join(FINETUNES)}")
        f = FINETUNES[n]
        if f.preset is not None and f.preset not in presets:
            keep = ",".join(x for x in names if x != n)
            raise ValueError(f"auto.finetunes names {n!r}, whose preset remac.preset={f.preset} this remac-ft does "
                             f"not have (presets: {', '.join(presets)}); drop it: auto.finetunes={keep}")
        out.append(f)
    if "base" not in names:
        raise ValueError("auto.finetunes must include base: naive is the reference every candidate is held to")
    return out


def mean_success(by_delay: dict[int, float]) -> float:
    return sum(by_delay.values()) / len(by_delay)


def choose(table: dict[str, dict[int, float]], tolerance: float = 0.02) -> tuple[str, list[dict]]:
    """(winner, one row per candidate) from validation success by delay, ``table[name][d]``;
    ``table`` is ordered as the candidates were listed and holds "naive"."""
    if "naive" not in table:
        raise ValueError("the validation table needs naive: every candidate is held to it")
    naive = table["naive"]
    rows, best, best_score = [], "naive", mean_success(naive)
    for name, sr in table.items():
        if set(sr) != set(naive):
            raise ValueError(f"candidate {name} was evaluated at delays {sorted(sr)}, naive at {sorted(naive)}")
        worst = min(sr[d] - naive[d] for d in naive)
        eligible = worst >= -tolerance - 1e-12
        score = mean_success(sr)
        rows.append({"candidate": name, "mean_success": score, "worst_vs_naive": worst, "eligible": eligible,
                     "success_by_delay": {str(d): sr[d] for d in sorted(sr)}})
        if eligible and score > best_score + 1e-12:
            best, best_score = name, score
    for r in rows:
        r["chosen"] = r["candidate"] == best
    return best, rows
