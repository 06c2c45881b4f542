"""ServiceCalls: a deactivation waits, bounded, until the running calls' responses are sent,
and refuses the calls that start meanwhile."""

from __future__ import annotations

import threading
import time

from relformer_ros.ros.service_calls import ServiceCalls


class _Service:
    """What ServiceCalls.watch needs of an rclpy Service: the send_response rclpy calls after
    the callback returned (here it records, optionally after a delay)."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.sent: list[str] = []
        self.delay_s = delay_s

    def send_response(self, response, header) -> None:
        time.sleep(self.delay_s)
        self.sent.append(response)


def test_calls_are_refused_until_opened_and_after_close():
    calls = ServiceCalls()
    assert not calls.begin("add_anchor")  # not yet activated
    calls.answered("add_anchor")
    calls.open()
    assert calls.begin("add_anchor")
    calls.answered("add_anchor")
    assert calls.close(1.0) == []
    assert not calls.begin("add_anchor")
    calls.answered("add_anchor")
    calls.open()  # activated again
    assert calls.begin("add_anchor")


def test_a_call_counts_until_its_response_is_sent_not_until_its_callback_returns():
    """rclpy sends the response after the callback returned: close waits for the send."""
    calls, service = ServiceCalls(), _Service(delay_s=0.3)
    calls.open()
    calls.watch(service, "save_anchors")
    assert calls.begin("save_anchors")  # the callback ran and returned
    sender = threading.Thread(target=service.send_response, args=("done", None))
    sender.start()
    assert calls.close(5.0) == []
    assert service.sent == ["done"]  # close returned after the send, not before
    sender.join(5.0)


def test_close_gives_up_after_its_timeout_and_names_the_calls_still_running():
    calls, load, add = ServiceCalls(), _Service(), _Service()
    calls.open()
    calls.watch(load, "load_anchors")
    calls.watch(add, "add_anchor")
    assert calls.begin("load_anchors")
    assert calls.close(0.1) == ["load_anchors"]
    assert not calls.begin("add_anchor")  # refused while the load still runs
    add.send_response("refused", None)
    assert calls.close(0.1) == ["load_anchors"]
    load.send_response("loaded", None)
    assert calls.close(0.1) == []
