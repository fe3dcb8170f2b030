"""Asynchronous execution and its evaluation (SPEC section 5).

Modules (imported on use, so ``import remac_ft.execution`` loads no simulator):

* ``delays``: valid (d, h) pairs and the delay models (fixed, noisy, spiky, window_max; replay);
* ``estimate``: the delay estimate robots send (windowed quantile, cold start out, consumption bound);
* ``schedule``: the chunk queue tick by tick (prefix, splice, adaptive schedule, starvation);
* ``traces``: recorded delay traces (`remac-ft robot out=`), read back for ``delay_model=replay``;
* ``strategies``: sync, naive, te, bid, rtc, remac, remac+rtc, remac+bid, remac+naive, ttrtc behind one interface;
* ``executor``: the simulated async protocol over lockstep episodes (``run_episodes``);
* ``metrics``: success with Wilson intervals, returns, steps to success, smoothness;
* ``evaluate``: ``run_eval(cfg)``, the function behind ``remac-ft eval``;
* ``report``: results.md tables and the plot;
* ``realtime``: the wall-clock loop (``run_ticks``) and the in-process real-time runner;
* ``toy``: a deterministic clock policy and env that make the protocol visible.
"""
