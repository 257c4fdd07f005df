"""ResentCall: an unanswered parameter request is sent again; the first answer that comes is
the result; nothing is left pending with the client."""

from __future__ import annotations

import threading

from rclpy.task import Future


class FakeClient:
    def __init__(self) -> None:
        self.sent: list[tuple[object, Future]] = []
        self.removed: list[Future] = []

    def call_async(self, request) -> Future:
        fut = Future()
        self.sent.append((request, fut))
        return fut

    def remove_pending_request(self, fut: Future) -> None:
        self.removed.append(fut)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_a_lost_answer_is_asked_again_and_the_other_request_dropped():
    from pmsm_common.ros_runtime import ResentCall

    cli, clock = FakeClient(), Clock()
    call = ResentCall(cli, 'req', resend_after=1.0, clock=clock)
    assert call.sent == 1 and not call.done()
    clock.t = 0.99
    assert not call.done() and call.sent == 1
    clock.t = 1.0
    assert not call.done() and call.sent == 2          # the first answer was dropped
    assert [r for r, _ in cli.sent] == ['req', 'req']  # the same request again
    cli.sent[1][1].set_result('answer 2')
    assert call.done() and call.result() == 'answer 2'
    assert cli.removed == [cli.sent[0][1]]             # the unanswered one is not left pending


def test_a_late_first_answer_is_the_result():
    from pmsm_common.ros_runtime import ResentCall

    cli, clock = FakeClient(), Clock()
    call = ResentCall(cli, 'req', resend_after=0.5, clock=clock)
    clock.t = 0.6
    assert not call.done() and call.sent == 2
    cli.sent[0][1].set_result('answer 1')
    assert call.done() and call.result() == 'answer 1'
    assert cli.removed == [cli.sent[1][1]]


def test_cancel_leaves_nothing_pending_and_no_resend_without_polling():
    from pmsm_common.ros_runtime import ResentCall

    cli, clock = FakeClient(), Clock()
    call = ResentCall(cli, 'req', resend_after=float('inf'), clock=clock)
    clock.t = 1e9
    assert not call.done() and call.sent == 1         # inf: never sent again
    assert call.result() is None
    call.cancel()
    assert cli.removed == [cli.sent[0][1]]


def test_wait_returns_on_an_answer_from_another_thread_and_times_out_without():
    from pmsm_common.ros_runtime import ResentCall

    cli = FakeClient()
    call = ResentCall(cli, 'req', resend_after=0.05)
    assert not call.wait(0.2)
    assert call.sent >= 3                              # resent while it waited
    fut = cli.sent[-1][1]
    threading.Timer(0.05, fut.set_result, ('late',)).start()
    assert call.wait(5.0)
    assert call.result() == 'late'
    assert set(cli.removed) == {f for _, f in cli.sent if f is not fut}
