"""``remac.preset=auto``: one command that returns the most delay-robust version of a policy.

* ``candidates``: the candidate finetunes as data, and the selection rule;
* ``run``: train every candidate beside the run (``RUN/auto/<finetune>``), evaluate each on
  validation episodes at the recipe's cells, keep the winner, report it on test episodes
  and write ``RUN/select.json``; resumable per candidate.
"""
