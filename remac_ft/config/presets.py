"""Named finetune recipes: ``remac.preset=paper|best`` resolves to documented keys.

A preset is a table of ordinary keys; it fills only the keys that the recipe and the
command line leave unset (explicit keys win), and the resolved recipe a run saves holds
the resulting keys, so re-reading it gives the same configuration.

``paper`` is the schema's defaults for these keys: the paper's REMAC, unchanged.
``best`` is provisional: the combination that docs/results.md's measurements support so
far (each key undoes one measured loss of the paper's method), to be replaced by the one
issue 13's comparison on the delay-sensitive variants selects on validation seeds:

* ``remac.anneal_delays=false``: the annealed interval starves a chunk's first rows
  (ACT, h = 4: +0.12 to +0.30 at d = 0-2 without annealing);
* ``remac.self_cond_rows=prefix``: A~ in every row trains diffusion on the base's own
  samples (-0.11 at d = 0; prefix-only self-conditioning recovers it; flow unchanged);
* ``sampling.init=noise``: A^0 = A_p is a start the flow's velocity field never trained
  from (0.08 vs 0.73 at d = 0, flow h = 4);
* ``remac.prefix_time=clean``: the held prefix rows carry the clean time (per-token time),
  so the model is told which rows are given; SPEC section 9's conditioning. Not measured
  yet; ACT has no time and refuses it, so ``best`` is for flow and diffusion.
"""

from __future__ import annotations

PRESETS: dict[str, dict[str, object]] = {
    "paper": {
        "remac.anneal_delays": True,
        "remac.self_cond_rows": "all",
        "remac.prefix_time": "chunk",
        "sampling.init": "prefix",
    },
    "best": {
        "remac.anneal_delays": False,
        "remac.self_cond_rows": "prefix",
        "remac.prefix_time": "clean",
        "sampling.init": "noise",
    },
}


def preset_keys(name: str) -> dict[str, object]:
    """The keys preset ``name`` sets; ValueError naming the valid presets."""
    if name not in PRESETS:
        raise ValueError(f"remac.preset must be one of {', '.join(PRESETS)}, got {name!r}")
    return dict(PRESETS[name])
