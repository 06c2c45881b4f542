"""ServiceCalls: a deactivation waits for the calls running, bounded, and refuses later ones."""

from __future__ import annotations

import threading
import time

from relformer_ros.ros.service_calls import ServiceCalls


def _hold(calls: ServiceCalls, name: str, release: threading.Event, started: threading.Event):
    def body() -> None:
        with calls.run(name) as accepted:
            assert accepted
            started.set()
            release.wait(10.0)

    thread = threading.Thread(target=body)
    thread.start()
    assert started.wait(5.0)
    return thread


def test_calls_are_refused_until_opened_and_after_close():
    calls = ServiceCalls()
    with calls.run("add_anchor") as accepted:
        assert not accepted  # not yet activated
    calls.open()
    with calls.run("add_anchor") as accepted:
        assert accepted
    assert calls.close(1.0) == []
    with calls.run("add_anchor") as accepted:
        assert not accepted
    calls.open()  # activated again
    with calls.run("add_anchor") as accepted:
        assert accepted


def test_close_waits_for_a_running_call_to_return():
    calls = ServiceCalls()
    calls.open()
    release, started = threading.Event(), threading.Event()
    thread = _hold(calls, "save_anchors", release, started)
    threading.Timer(0.2, release.set).start()
    t0 = time.monotonic()
    assert calls.close(5.0) == []
    waited = time.monotonic() - t0
    assert 0.15 < waited < 5.0, waited
    thread.join(5.0)


def test_close_gives_up_after_its_timeout_and_names_the_calls_still_running():
    calls = ServiceCalls()
    calls.open()
    release, started = threading.Event(), threading.Event()
    thread = _hold(calls, "load_anchors", release, started)
    try:
        assert calls.close(0.1) == ["load_anchors"]
        with calls.run("add_anchor") as accepted:
            assert not accepted  # refused while the load still runs
    finally:
        release.set()
        thread.join(5.0)
    assert calls.close(0.1) == []
