"""The watchdog thread: its period, its independence from a blocked caller, errors, stop."""

import threading
import time

import pytest
from pmsm_common.realtime import RtRequest
from pmsm_common.watchdog import Watchdog


def test_checks_on_its_own_thread_while_the_caller_is_blocked():
    calls = []
    wd = Watchdog(0.005, lambda: calls.append(threading.current_thread().name), 'wd_test')
    wd.start()
    blocker = threading.Event()
    blocker.wait(0.2)            # the caller's thread blocks; the watchdog goes on
    wd.stop()
    assert len(calls) >= 5 and set(calls) == {'wd_test'}
    assert not wd.alive
    n = len(calls)
    time.sleep(0.05)
    assert len(calls) == n       # nothing after stop()


def test_an_error_is_reported_and_the_thread_goes_on():
    seen, n = [], [0]

    def check():
        n[0] += 1
        if n[0] == 2:
            raise RuntimeError('boom')

    wd = Watchdog(0.002, check, on_error=seen.append).start()
    deadline = time.monotonic() + 5.0
    while n[0] < 5 and time.monotonic() < deadline:
        time.sleep(0.005)
    wd.stop()
    assert n[0] >= 5 and len(seen) == 1 and str(seen[0]) == 'boom'


def test_real_time_request_is_applied_in_the_thread_and_reported():
    got = []
    wd = Watchdog(0.01, lambda: None, rt=RtRequest(cpu_affinity=(0,)), on_ready=got.append)
    wd.start()
    deadline = time.monotonic() + 5.0
    while not got and time.monotonic() < deadline:
        time.sleep(0.005)
    wd.stop()
    assert got and got[0] is wd.report
    assert got[0].cpus == (0,) or got[0].refusals       # applied, or refused and said


@pytest.mark.parametrize('period', [0.0, -1.0, float('nan')])
def test_bad_period(period):
    with pytest.raises(ValueError, match='period'):
        Watchdog(period, lambda: None)
