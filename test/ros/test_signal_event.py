"""SignalSafeEvent: set from a signal handler while the main thread waits on it, never stuck.

With ``threading.Event`` in its place the script below does not finish: a SIGALRM lands while
the main thread holds the event's lock inside ``wait``, the handler's ``set()`` waits for that
lock, the next alarm nests another handler, until RecursionError (one Ctrl-C: a hang for ever;
the bag player needed SIGKILL now and then).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

from relformer_ros.ros.signal_event import SignalSafeEvent

SCRIPT = """
import signal, sys, time
from relformer_ros.ros.signal_event import SignalSafeEvent
event, signals, rounds = SignalSafeEvent(), 0, 0
def handler(*_):
    global signals
    signals += 1
    event.set()
signal.signal(signal.SIGALRM, handler)
signal.setitimer(signal.ITIMER_REAL, 0.002, 0.002)
end = time.monotonic() + 3.0
while time.monotonic() < end:
    event.close()
    event = SignalSafeEvent()
    while not event.wait(0.0001):
        pass
    rounds += 1
signal.setitimer(signal.ITIMER_REAL, 0, 0)
print(f"rounds {rounds} signals {signals}")
"""


def test_a_signal_handler_sets_it_while_the_main_thread_waits():
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    rounds = int(proc.stdout.split()[1])
    assert rounds > 100, proc.stdout  # each round waited for a signal's set()


def test_it_waits_its_timeout_wakes_every_waiter_at_once_and_stays_set():
    event = SignalSafeEvent()
    try:
        start = time.monotonic()
        assert event.wait(0.05) is False
        assert time.monotonic() - start >= 0.05
        woke = []
        waiters = [threading.Thread(target=lambda: woke.append(event.wait(30.0))) for _ in range(3)]
        for t in waiters:
            t.start()
        time.sleep(0.1)
        start = time.monotonic()
        event.set()
        for t in waiters:
            t.join(5.0)
        assert woke == [True, True, True] and time.monotonic() - start < 5.0
        assert event.is_set() and event.wait(10.0) is True
    finally:
        event.close()
    longest = SignalSafeEvent()  # beyond poll()'s 2^31 ms: polled again (OverflowError)
    try:
        threading.Timer(0.1, longest.set).start()
        assert longest.wait(3e7) is True
    finally:
        longest.close()
    event.set()  # after close: the flag only (its descriptors are not written)
    assert event.is_set() and event.wait(1.0) is True
