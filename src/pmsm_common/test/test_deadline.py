"""Deadline accounting against the nominal schedule (pure: times are given, not read)."""

from __future__ import annotations

import pytest
from pmsm_common.deadline import MISS_LOG, DeadlineAccount, Miss

T = 1_000_000            # 1 ms [ns]
TOL = T // 2


def run(acc: DeadlineAccount, works: list[tuple[float, float]]) -> list[str]:
    """Record work given in periods: (start, duration) -> the verdicts."""
    return [acc.record(int(s * T), int(s * T + d * T)) for s, d in works]


def test_every_period_on_time():
    acc = DeadlineAccount(T, TOL)
    acc.start(0)
    assert run(acc, [(n + 0.1, 0.2) for n in range(100)]) == ['on_time'] * 100
    s = acc.stats(100 * T)
    assert (s.periods, s.on_time, s.missed, s.late, s.overruns, s.skipped, s.extra) == \
        (100, 100, 0, 0, 0, 0, 0)
    assert s.on_time_percent == 100.0
    assert s.lateness_max_s == pytest.approx(0.1e-3, abs=1e-8)
    assert s.work_max_s == pytest.approx(0.2e-3, abs=1e-8)


def test_late_overrun_and_skipped_are_missed():
    acc = DeadlineAccount(T, TOL)
    acc.start(0)
    verdicts = run(acc, [(0.0, 0.1),       # on time
                         (1.7, 0.1),       # late (0.7 > 0.5)
                         (2.1, 1.5),       # overrun: ends at 3.6, in window 3
                         (3.8, 0.1),       # window 3, late
                         # windows 4, 5, 6 skipped (a stall of the loop)
                         (7.05, 0.1),      # on time
                         (7.9, 0.05),      # a second start in window 7: extra
                         (8.0, 0.1)])      # on time
    assert verdicts == ['on_time', 'late', 'overrun', 'late', 'on_time', 'extra', 'on_time']
    s = acc.stats(9 * T)                   # windows 0..8 closed
    assert s.periods == 9
    assert (s.on_time, s.late, s.overruns, s.skipped, s.extra) == (3, 2, 1, 3, 1)
    assert s.missed == 6 == s.late + s.overruns + s.skipped
    assert s.on_time_percent == pytest.approx(100 * 3 / 9)
    # each miss is kept, with its window, until taken (a run of skipped windows is one)
    got = [(m.window, m.kind, m.count) for m in acc.take_misses()]
    assert got == [(1, 'late', 1), (2, 'overrun', 1), (3, 'late', 1), (4, 'skipped', 3)]
    assert acc.take_misses() == []
    late = Miss(0, 1, 'late', 1, int(0.7 * T), int(0.1 * T))
    assert late.text(T) == '1@1.0ms late 700/100us'
    assert Miss(0, 4, 'skipped', 3, 0, 0).text(T) == '4@4.0ms skipped x3'


def test_the_miss_log_is_bounded_between_takes():
    acc = DeadlineAccount(T, TOL)
    acc.start(0)
    run(acc, [(n + 0.9, 0.05) for n in range(MISS_LOG + 5)])     # every period late
    assert len(acc.take_misses()) == MISS_LOG and acc.misses_dropped == 5


def test_late_and_overrun_in_one_period_count_once_as_missed():
    acc = DeadlineAccount(T, TOL)
    acc.start(0)
    assert run(acc, [(0.9, 0.5)]) == ['late_overrun']
    s = acc.stats(2 * T)
    assert (s.periods, s.on_time, s.late, s.overruns, s.skipped, s.missed) == (2, 0, 1, 1, 1, 2)


def test_windows_not_yet_closed_are_not_owed():
    acc = DeadlineAccount(T, TOL)
    acc.start(10 * T)                      # origin in the future
    assert acc.stats(5 * T).periods == 0
    acc.record(10 * T + 1000, 10 * T + 2000)
    s = acc.stats(10 * T + 5000)           # window 0 open and served
    assert (s.periods, s.on_time, s.skipped) == (1, 1, 0)
    s = acc.stats(12 * T + 5000)           # window 1 closed unserved, window 2 open, unserved
    assert (s.periods, s.on_time, s.skipped) == (2, 1, 1)


def test_a_wake_slightly_early_serves_the_window_it_waited_for():
    acc = DeadlineAccount(T, TOL, early_ns=20_000)
    acc.start(0)
    assert acc.record(T - 5_000, T + 100_000) == 'on_time'     # 5 us early: window 1
    assert acc.record(2 * T - 30_000, 2 * T) == 'extra'         # 30 us early: still window 1
    s = acc.stats(2 * T)
    assert (s.periods, s.on_time, s.skipped, s.extra) == (2, 1, 1, 1)


def test_stop_and_restart_add_up_and_a_pause_owes_nothing():
    acc = DeadlineAccount(T, TOL)
    acc.start(0)
    run(acc, [(n + 0.1, 0.1) for n in range(10)])
    acc.stop(10 * T + T // 2)
    assert not acc.running
    s = acc.stats(50 * T)                  # stopped: nothing more is owed
    assert (s.periods, s.on_time, s.skipped) == (10, 10, 0)
    acc.start(100 * T + 300_000)           # resumed on a new phase
    for n in range(5):
        acc.record(100 * T + 300_000 + n * T + 1000, 100 * T + 300_000 + n * T + 2000)
    s = acc.stats(100 * T + 300_000 + 7 * T)
    assert (s.periods, s.on_time, s.skipped) == (17, 15, 2)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match='period_ns'):
        DeadlineAccount(0, 0)
    with pytest.raises(ValueError, match='tolerance_ns'):
        DeadlineAccount(T, T)
    with pytest.raises(RuntimeError, match='stopped'):
        DeadlineAccount(T, 0).record(0, 1)
