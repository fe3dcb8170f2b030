"""VLASH (mit-han-lab/vlash): training-time offsets for absolute joint-target policies.

* ``offsets``: the offset transform of a training batch and of a query at inference;
* ``train``: the LoRA finetune (``remac-ft fit remac.method=vlash``), written to ``RUN/vlash``
  in the REMAC adapter layout (so ``merge`` and evaluation load it the same way).
"""
