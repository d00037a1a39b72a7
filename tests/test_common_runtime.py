"""The node runtime: the worker thread's order, overflow, stop rules and idle hook; the stop event."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time

import pytest

from common.runtime import Worker, stop_on_signals

log = logging.getLogger("test.runtime")


def _gate_worker(**kw):
    """A worker whose first item blocks until ``gate`` is set, and the list of items it handled."""
    gate, started, seen = threading.Event(), threading.Event(), []

    def handle(item):
        if item == "block":
            started.set()
            assert gate.wait(5)
        seen.append(item)

    worker = Worker("test-worker", handle, log, **kw)
    worker.put("block")
    assert started.wait(5)
    return worker, gate, seen


def test_items_are_handled_in_order_and_close_drains():
    worker, gate, seen = _gate_worker()
    for i in range(5):
        assert worker.put(i)
    gate.set()
    assert worker.close(drain=True)
    assert seen == ["block", 0, 1, 2, 3, 4]
    assert not worker.put(5), "a closed worker refuses items"


def test_close_without_drain_finishes_the_item_in_progress_and_drops_the_rest():
    worker, gate, seen = _gate_worker()
    for i in range(3):
        worker.put(i)
    threading.Timer(0.2, gate.set).start()
    assert worker.close(drain=False)
    assert seen == ["block"]
    assert worker.dropped == 3


def test_refuse_overflow_keeps_the_waiting_items():
    worker, gate, seen = _gate_worker(maxsize=2)
    assert worker.put(1) and worker.put(2)
    assert not worker.put(3)
    gate.set()
    worker.close()
    assert seen == ["block", 1, 2]


def test_drop_oldest_keeps_the_newest_by_count_and_by_bytes():
    dropped = []
    worker, gate, seen = _gate_worker(maxsize=2, overflow="drop_oldest", on_drop=dropped.append)
    for b in (b"a", b"b", b"c"):
        assert worker.put(b)
    gate.set()
    worker.close()
    assert seen == ["block", b"b", b"c"] and dropped == [b"a"] and worker.dropped == 1

    dropped.clear()
    worker, gate, seen = _gate_worker(max_bytes=10, overflow="drop_oldest", on_drop=dropped.append)
    worker.put(b"x" * 4)
    worker.put(b"y" * 4)
    worker.put(b"z" * 4)  # 12 bytes would wait: the oldest goes
    worker.put(b"w" * 30)  # larger than the bound on its own: everything older goes, it is kept
    assert worker.queued_bytes == 30
    gate.set()
    worker.close()
    assert seen == ["block", b"w" * 30]
    assert dropped == [b"x" * 4, b"y" * 4, b"z" * 4]


def test_an_exception_is_logged_and_the_worker_goes_on(caplog):
    seen = []

    def handle(item):
        if item == "bad":
            raise RuntimeError("boom")
        seen.append(item)

    worker = Worker("test-worker", handle, log)
    with caplog.at_level(logging.ERROR, logger="test.runtime"):
        worker.put("bad")
        worker.put("good")
        worker.close()
    assert seen == ["good"]
    assert any("boom" in r.exc_text for r in caplog.records if r.exc_text)


def test_on_idle_runs_when_the_timeout_passes_and_the_timeout_may_move():
    idle, waits = threading.Event(), []

    def timeout():
        waits.append(time.monotonic())
        return None if len(waits) > 3 else 0.05

    worker = Worker("test-worker", lambda item: None, log, timeout=timeout, on_idle=idle.set)
    assert idle.wait(5)
    time.sleep(0.3)
    n = len(waits)
    time.sleep(0.2)
    assert len(waits) == n, "a timeout of None waits for an item without waking"
    worker.put("x")
    time.sleep(0.2)
    worker.close()
    assert len(waits) > n, "after an item the worker asks for its timeout again"


def test_overflow_rule_is_checked():
    with pytest.raises(ValueError, match="overflow"):
        Worker("test-worker", print, log, overflow="drop_newest")


def test_stop_on_signals_sets_the_event():
    old = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    try:
        stop = stop_on_signals()
        assert not stop.is_set()
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5)
    finally:
        signal.signal(signal.SIGTERM, old[0])
        signal.signal(signal.SIGINT, old[1])


def test_stop_on_signals_off_the_main_thread_installs_nothing():
    before = signal.getsignal(signal.SIGTERM)
    out = []
    t = threading.Thread(target=lambda: out.append(stop_on_signals()))
    t.start()
    t.join()
    assert isinstance(out[0], threading.Event)
    assert signal.getsignal(signal.SIGTERM) is before
