"""Shared by the study engine's tests: an executor that runs each job in the test's process."""

from __future__ import annotations

#: a tiny study's runs, base and flow setup (smoke sizes; {data}: the demonstrations; EXTRA:
#: more finetune overrides), after its `note:` and before its finetunes and stages
TINY_HEAD = """\
runs: runs/study
episodes: 1
num_envs: 1
results_dir: results
comparison_file: tiny.json
bases:
  b0: {{recipe: flow_transfer_cube, seed: 0, run_dir: runs/b0,
        overrides: [smoke=true, "data.dir={data}", logger=none, pretrain.max_steps=3, pretrain.val_every=3]}}
setups:
  flow: {{policy: flow, recipe: flow_transfer_cube, bases: {{0: b0}}, runs: flow, variant: tiny, chunk: 16,
          overrides: [smoke=true, "data.dir={data}", logger=none, remac.train.max_steps=3, remac.train.val_every=3EXTRA]}}
"""


class InProcess:
    """Runs each job's payload in this process (really run), reporting as an executor does."""

    slots = 1

    def __init__(self):
        self.done = []

    def submit(self, payload, cpus=1, gpus=0):
        from remac_ft.studies.executors import run_payload

        try:
            self.done.append((payload["key"], run_payload(payload), None))
        except Exception as e:  # noqa: BLE001 - the engine reports it
            self.done.append((payload["key"], None, e))

    def wait(self, timeout):
        out, self.done = self.done, []
        return out

    def close(self):
        pass
