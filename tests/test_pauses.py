"""deploy.pauses: the heap frozen out of the collector's scans, and a slow reply's cause
(gc / cpu / sched) told apart, alone and inside the server (real gRPC over loopback)."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from remac_ft.deploy.pauses import GcPauses, SlowCalls, freeze_heap
from test_deploy import client, server  # noqa: F401 (server: the fixture)
from test_serve_core import _req


def test_freeze_heap_takes_existing_objects_out_of_the_scans():
    kept = [[i] for i in range(1000)]  # container objects: tracked by the collector
    try:
        assert freeze_heap() >= len(kept)
        tracked = {id(o) for o in gc.get_objects()}
        assert not any(id(o) in tracked for o in kept)  # frozen: no collection walks them
        later = [0]
        assert id(later) in {id(o) for o in gc.get_objects()}  # what comes after still is
    finally:
        gc.unfreeze()
    assert id(kept[0]) in {id(o) for o in gc.get_objects()}


def test_gc_pauses_times_collections_until_removed():
    p = GcPauses().install()
    try:
        gc.collect()
        assert p.count >= 1 and p.total_s > 0 and p.longest_s > 0
        p.reset()
        assert p.count == 0 and p.total_s == 0
        gc.collect()
        assert p.count == 1
    finally:
        p.remove()
    n = p.count
    gc.collect()
    assert p.count == n


def test_slow_calls_names_the_cause():
    lines = []
    s = SlowCalls(lines.append, warmup=5, log_first=2)
    for _ in range(5):
        assert s.record(0.010, 0.010) is None
    assert s.record(0.015, 0.015) is None  # under 2x the median and median + 10 ms
    assert s.record(0.037, 0.015) == "sched"  # waited: neither computing nor collecting
    assert s.record(0.037, 0.036) == "cpu"
    assert s.record(0.040, 0.012, gc_s=0.025) == "gc"
    assert s.counts == {"gc": 1, "cpu": 1, "sched": 1} and s.calls == 9
    assert len(lines) == 2 and "slow inference (sched)" in lines[0] and "37.0 ms" in lines[0]
    assert "counted, not logged" in lines[1]
    assert "3 slow inferences of 9" in s.summary()
    with pytest.raises(ValueError, match="factor"):
        SlowCalls(factor=0.5)


def test_the_server_counts_a_descheduled_model_call(server):
    srv, pol = server()
    c = client(srv)
    sid = c.connect().session_id
    pol.latency_s = 0.002
    for t in range(1, 31):
        assert not c.stub.Predict(_req(sid, tick=t), timeout=5).superseded
    assert srv.servicer.slow.slow == 0
    pol.latency_s = 0.060  # a sleep: wall time without the thread's CPU, as when the machine preempts it
    reply = c.stub.Predict(_req(sid, tick=31), timeout=5)
    assert reply.compute_s > 0.05 and np.isfinite(reply.compute_s)
    assert srv.servicer.slow.counts == {"gc": 0, "cpu": 0, "sched": 1}
    c.close()
