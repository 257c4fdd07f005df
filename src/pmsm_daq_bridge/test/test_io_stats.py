"""I/O time per status window and the onset of deadline misses (pmsm_daq_bridge.io_stats)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pmsm_daq_bridge.io_stats import IoWindow, MissOnset


def test_window_summary_last_mean_percentiles_max():
    w = IoWindow()
    reads = [100_000, 300_000, 200_000, 900_000]           # ns
    for i, r in enumerate(reads):
        w.record(r, 50_000, r + 50_000, ai_samples=10 - i,
                 sample_to_write_ns=None if i == 1 else 7_000)
    s = w.summary()
    assert s['read_us_last'] == 900.0 and s['read_us_max'] == 900.0
    assert s['read_us_mean'] == pytest.approx(375.0)
    assert s['read_us_p50'] == pytest.approx(np.percentile([100, 300, 200, 900], 50))
    assert s['io_us_last'] == 950.0 and s['io_us_mean'] == pytest.approx(425.0)
    assert s['write_us_mean'] == 50.0
    # sample_to_write only over the periods that had a new command
    assert s['sample_to_write_us_mean'] == 7.0 and s['sample_to_write_us_last'] == 7.0
    assert (s['ai_samples_min'], s['ai_samples_p50'], s['ai_samples_max']) == (7, 8.5, 10)
    assert s['io_window_periods'] == 4 and s['io_us_max_all'] == 950.0
    # a new window: empty, but the all-time maximum stays
    e = w.summary()
    assert e['io_window_periods'] == 0 and math.isnan(e['io_us_mean'])
    assert math.isnan(e['read_us_last']) and e['io_us_max_all'] == 950.0
    w.record(1_000, 1_000, 2_000)
    s = w.summary()
    assert s['io_us_last'] == 2.0 and s['io_us_max'] == 2.0 and s['io_us_max_all'] == 950.0


def test_window_ring_keeps_the_latest_in_order():
    w = IoWindow(capacity=4)
    for k in range(1, 11):
        w.record(k * 1000, 0, k * 1000)
    s = w.summary()
    assert s['io_window_periods'] == 10
    assert s['io_us_last'] == 10.0 and s['io_us_mean'] == pytest.approx(8.5)   # 7, 8, 9, 10
    with pytest.raises(ValueError, match='capacity'):
        IoWindow(capacity=0)


def test_empty_window_is_nan():
    s = IoWindow().summary()
    assert s['io_window_periods'] == 0
    assert all(math.isnan(v) for k, v in s.items() if k != 'io_window_periods')


def test_miss_onset_once_per_episode():
    m = MissOnset(quiet_s=5.0)
    assert not m.active and m.update(0, 0.0) == 0
    assert m.update(3, 1.0) == 3 and m.active and m.episodes == 1     # misses begin: once
    assert m.update(7, 2.0) == 0 and m.update(9, 3.0) == 0             # same episode
    assert m.update(9, 7.9) == 0 and m.active                          # 4.9 s quiet
    assert m.update(9, 8.0) == 0 and not m.active                      # 5 s quiet: over
    assert m.update(10, 20.0) == 1 and m.episodes == 2                 # a new episode
    assert m.update(10, 21.0) == 0


def test_miss_onset_refuses_a_negative_quiet_time():
    with pytest.raises(ValueError, match='quiet_s'):
        MissOnset(quiet_s=-1.0)


def test_take_then_summary_equals_summary_and_resets():
    w, v = IoWindow(capacity=8), IoWindow(capacity=8)
    for i in range(13):     # wraps the ring
        for x in (w, v):
            x.record(1000 * i, 2000 + i, 3000 * i, ai_samples=i % 3 + 1,
                     sample_to_write_ns=None if i % 4 == 0 else 500 * i)
    snap = w.take()
    assert snap.periods == 13 and snap.t_ns.shape == (8, 4)
    assert snap.t_ns[0, 0] == 5000 and snap.t_ns[-1, 0] == 12000   # oldest first
    assert snap.summary() == v.summary()
    assert w.summary()['io_window_periods'] == 0
