"""daq_bridge as a running node with the fake backend: conversion, safety, errors, shutdown;
and the process without the NI-DAQmx runtime."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from pmsm_common.drive import DRIVE
from pmsm_daq_bridge.backends import FakeBackend
from pmsm_daq_bridge.daq_bridge_node import DaqBridgeNode
from pmsm_daq_bridge.ros_status import ERROR, STATUS_QOS, WARN, status_values
from rclpy.parameter import Parameter

NS = '/pmsm'
SPV = DRIVE.speed_per_volt


def _numbers(msg: DiagnosticStatus) -> dict[str, float]:
    """The numeric values of a ~/status message (true/false and text left out)."""
    out = {}
    for k, x in status_values(msg).items():
        try:
            out[k] = float(x)
        except ValueError:
            pass
    return out


def make(ros, backend=None, **params) -> DaqBridgeNode:
    params.setdefault('backend', 'fake')
    params.setdefault('rate_hz', 200.0)
    over = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(DaqBridgeNode(context=ros.context, namespace=NS, parameter_overrides=over,
                                 backend=backend))


def test_conversion_clamp_nan_and_watchdog(ros, probe_factory):
    bridge = make(ros, command_timeout=5.0)  # NaN-only commands do not feed the watchdog
    fake = bridge.backend
    assert isinstance(fake, FakeBackend)
    probe = probe_factory('daq_bridge', answer=lambda m: 2.0)
    target = 2.0 * DRIVE.model.static_gain * SPV
    # speed = the device's speed-volts times speed_per_volt; the device saw 2 V
    assert ros.spin_until(lambda: len(probe.samples) >= 300 and abs(
        probe.samples[-1].velocity[0] - target) < 2e-3 * target, 20.0)
    assert probe.samples[-1].name == ['motor']
    assert 2.0 in fake.writes
    probe.answer = lambda m: 9.0
    assert ros.spin_until(lambda: fake.writes[-1] == 5.0, 5.0)
    assert bridge.guard.counters.clamped > 0
    probe.answer = lambda m: math.nan
    n = len(fake.writes)
    assert ros.spin_until(lambda: bridge.guard.counters.rejected >= 5, 5.0)
    assert all(w == 5.0 for w in fake.writes[n:])   # last valid command held
    assert probe.set_params(ros, command_timeout=0.1)[0].successful
    probe.answer = None
    assert ros.spin_until(lambda: fake.writes[-1] == 0.0, 5.0)
    assert bridge.guard.counters.stale_events >= 1
    assert all(0.0 <= w <= 5.0 for w in fake.writes)


def test_device_error_zero_volts_report_and_reconnect(ros, probe_factory):
    bridge = make(ros, reconnect_period=0.05, **{'fake.fail_after': 120, 'fake.fail_for': 4})
    fake = bridge.backend
    status: list[DiagnosticStatus] = []
    probe = probe_factory('daq_bridge', answer=lambda m: 3.0)
    probe.node.create_subscription(DiagnosticStatus, f'{NS}/daq_bridge/status',
                                   status.append, STATUS_QOS)
    assert ros.spin_until(lambda: bridge.reconnects >= 1 and len(probe.samples) > 100, 15.0)
    assert bridge.device_errors >= 1
    errors = [m for m in status if m.message.startswith('error: fake device error')]
    assert errors and all(m.level == ERROR for m in errors)
    assert errors[0].name == f'{NS}/daq_bridge'
    assert ros.spin_until(lambda: status[-1].message == 'connected', 5.0)
    # the outage is counted: the periods without a sample are skipped (missed deadlines)
    assert int(status_values(status[-1])['skipped']) >= 1
    assert fake.closes >= 1
    # after the error the output went to 0 V before the device was released
    assert 0.0 in probe.applied
    n = len(probe.samples)
    assert ros.spin_until(lambda: len(probe.samples) > n + 20, 5.0)   # sampling again


def test_shutdown_puts_zero_volts(ros, probe_factory):
    bridge = make(ros)
    fake = bridge.backend
    probe = probe_factory('daq_bridge', answer=lambda m: 4.0)
    assert ros.spin_until(lambda: fake.writes and fake.writes[-1] == 4.0, 10.0)
    bridge.stop()
    assert fake.writes[-1] == 0.0 and not fake.is_open
    assert ros.spin_until(lambda: probe.applied and probe.applied[-1] == 0.0, 5.0)


def test_parameter_refusals(ros, probe_factory):
    make(ros)
    probe = probe_factory('daq_bridge')
    r = probe.set_params(ros, device='Dev2')
    assert not r[0].successful and 'read-only' in r[0].reason
    r = probe.set_params(ros, command_timeout=-1.0)
    assert not r[0].successful and 'out of range' in r[0].reason
    r = probe.set_params(ros, command_timeout=0.5)
    assert r[0].successful


def test_without_nidaqmx_runtime_one_line_and_nonzero_exit(procs):
    p = procs.start(['daq_bridge', '--ros-args', '-r', '__ns:=/pmsm'], name='daq_bridge')
    rc = p.popen.wait(60)
    out = p.output()
    assert rc != 0
    assert 'Traceback' not in out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'NI-DAQmx' in lines[0], out


def test_bad_parameters_exit_2_without_traceback(procs):
    p = procs.start(['sim_plant', '--ros-args', '-p', 'rate_hz:=0.0'], name='sim_plant')
    assert p.popen.wait(60) == 2
    out = p.output()
    assert 'Traceback' not in out and 'rate_hz' in out
    p = procs.start(['sim_plant', '--ros-args', '-p', 'den:=[0.0, 0.0]'], name='sim_plant')
    assert p.popen.wait(60) == 2
    assert 'Traceback' not in p.output()


def test_fake_bridge_process_stops_cleanly_at_zero_volts(procs):
    p = procs.start(['daq_bridge', '--ros-args', '-r', '__ns:=/pmsm', '-p', 'backend:=fake'],
                    name='daq_bridge_fake')
    assert p.wait_for(r'daq_bridge: backend=fake', 60.0), p.output()
    assert p.stop() == 0
    out = p.output()
    assert 'stopped: 0 V out' in out and 'Traceback' not in out


class StallingBackend(FakeBackend):
    """A fake device whose read takes ``stall`` periods every ``every``-th call: an overloaded
    loop, deliberately."""

    def __init__(self, ts: float, every: int, stall: float) -> None:
        super().__init__(ts=ts)
        self.every, self.stall_s = every, stall * ts
        self.reads = 0
        self.stalls = 0

    def read_speed_volts(self) -> float:
        self.reads += 1
        if self.reads % self.every == 0:
            self.stalls += 1
            time.sleep(self.stall_s)
        return super().read_speed_volts()


def test_deadline_accounting_counts_an_overloaded_loop(ros, probe_factory):
    # every 25th period the device read takes 3.7 periods: that period overruns (its work
    # ends in the window after next), the next two windows pass without a sample (skipped)
    # and the third is late or skipped; a loaded machine can only add misses
    rate = 100.0
    backend = StallingBackend(1.0 / rate, every=25, stall=3.7)
    bridge = make(ros, backend=backend, rate_hz=rate, status_period=0.1)
    status: list[DiagnosticStatus] = []
    probe = probe_factory('daq_bridge', answer=lambda m: 1.0)
    probe.node.create_subscription(DiagnosticStatus, f'{NS}/daq_bridge/status',
                                   status.append, STATUS_QOS)
    # four stalls and the windows after the fourth one (read 100 stalls; by read 104 the
    # three windows after it are accounted): a stop right at a stall would cut its count short
    assert ros.spin_until(lambda: backend.reads >= 4 * backend.every + 4, 30.0)
    assert _numbers(status[-1])['speed_subscribers'] == 1     # the probe
    bridge.stop()
    assert ros.spin_until(lambda: status and status[-1].message == 'stopped', 5.0)
    v = _numbers(status[-1])
    stalls = backend.stalls
    assert v['overruns'] >= stalls
    assert v['skipped'] >= 2 * stalls
    assert v['missed'] >= 4 * stalls
    assert v['periods'] == v['on_time'] + v['missed']
    # every window is owed once: served by one sample, or skipped
    assert v['periods'] == v['skipped'] + v['samples'] - v['extra']
    assert v['on_time_percent'] == 100.0 * v['on_time'] / v['periods']
    assert v['work_max_s'] >= 3.7 / rate
    assert any(m.level == WARN for m in status)


# ------------------------------------------------------------------- the device's limits
def test_rate_beyond_the_device_limit_is_refused_before_the_device_is_touched(ros):
    from pmsm_common.params import ParamError

    backend = FakeBackend(ts=1.0 / 200.0)
    with pytest.raises(ParamError, match=r'rate_hz 200 Hz is beyond the device limit '
                       r'max_rate_hz 150 Hz.*allow_beyond_device_limit'):
        make(ros, backend=backend, rate_hz=200.0, max_rate_hz=150.0)
    assert backend.opens == 0 and backend.writes == []      # no task started, nothing written


def test_rate_beyond_the_device_limit_allowed_runs_and_says_so(ros, probe_factory):
    bridge = make(ros, rate_hz=200.0, max_rate_hz=150.0, allow_beyond_device_limit=True,
                  status_period=0.1)
    status: list[DiagnosticStatus] = []
    probe = probe_factory('daq_bridge', answer=lambda m: 1.0)
    probe.node.create_subscription(DiagnosticStatus, f'{NS}/daq_bridge/status',
                                   status.append, STATUS_QOS)
    assert ros.spin_until(lambda: len(probe.samples) > 20 and status, 10.0)
    v = status_values(status[-1])
    assert v['beyond_device_limit'] == 'true' and float(v['max_rate_hz']) == 150.0
    # the limit cannot be re-imposed under the running loop
    r = probe.set_params(ros, allow_beyond_device_limit=False)
    assert not r[0].successful and 'beyond the device limit' in r[0].reason
    assert bridge.get_parameter('allow_beyond_device_limit').value


USB = {'PMSM_PROFILE': 'usb6008'}


def test_process_refuses_a_rate_beyond_the_usb6008_in_one_line(procs):
    p = procs.start(['daq_bridge', '--ros-args', '-r', '__ns:=/pmsm', '-p', 'backend:=fake',
                     '-p', 'rate_hz:=200.0'], name='daq_bridge_beyond', env=USB)
    assert p.popen.wait(60) == 2
    out = p.output()
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'Traceback' not in out, out
    assert 'beyond the device limit max_rate_hz 150 Hz' in lines[0]
    assert 'NI USB-6008' in lines[0] and 'allow_beyond_device_limit' in lines[0]


def test_process_allowed_beyond_the_usb6008_warns(procs):
    p = procs.start(['daq_bridge', '--ros-args', '-r', '__ns:=/pmsm', '-p', 'backend:=fake',
                     '-p', 'rate_hz:=200.0', '-p', 'allow_beyond_device_limit:=true'],
                    name='daq_bridge_allowed', env=USB)
    assert p.wait_for(r'beyond the device limit 150 Hz .*running anyway', 60.0), p.output()
    assert p.stop() == 0
    assert 'stopped: 0 V out' in p.output()


def test_ai_clock_beyond_the_device_is_refused(ros):
    from pmsm_common.params import ParamError

    with pytest.raises(ParamError, match='at most 10 samples per period'):
        make(ros, rate_hz=1000.0, ai_oversample=11, ai_max_rate_hz=10000.0)


# ------------------------------------------------------------------- AI read
def _rest_speeds(ros, probe_factory, ns: str, n_over: int) -> tuple[np.ndarray, dict]:
    over = {'backend': 'fake', 'rate_hz': 100.0, 'ai_oversample': n_over,
            'fake.noise_std': 0.05, 'fake.ripple_amplitude': 0.2, 'fake.ripple_hz': 130.0,
            'status_period': 0.2}
    bridge = ros.add(DaqBridgeNode(context=ros.context, namespace=ns, parameter_overrides=[
        Parameter(k, value=v) for k, v in over.items()]))
    status: list[DiagnosticStatus] = []
    probe = probe_factory('daq_bridge', ns=ns, answer=lambda m: 0.0)
    probe.node.create_subscription(DiagnosticStatus, f'{ns}/daq_bridge/status',
                                   status.append, STATUS_QOS)
    assert ros.spin_until(lambda: len(probe.samples) >= 300, 30.0)
    bridge.stop()
    assert ros.spin_until(lambda: status and status[-1].message == 'stopped', 5.0)
    speeds = np.array([m.velocity[0] for m in probe.samples[:300]]) / SPV
    return speeds, status_values(status[-2])


def test_oversampled_ai_is_quieter_and_rejects_the_ripple(ros, probe_factory):
    # at rest, 50 mV of noise and a 0.2 V ripple at 130 Hz (above the 50 Hz Nyquist frequency
    # of a 100 Hz loop): one sample a period reads about 0.15 V rms; the mean of 10 about
    # 0.032 V rms (the ripple through the boxcar's gain 0.2, the noise / sqrt(10))
    one, s1 = _rest_speeds(ros, probe_factory, '/one', 1)
    ten, s10 = _rest_speeds(ros, probe_factory, '/ten', 10)
    rms1, rms10 = np.sqrt(np.mean(one**2)), np.sqrt(np.mean(ten**2))
    assert rms1 == pytest.approx(math.sqrt(0.2**2 / 2 + 0.05**2), rel=0.1)
    assert rms10 < 0.3 * rms1
    assert float(s1['ai_samples_p50']) == 1.0 and float(s10['ai_samples_p50']) == 10.0
    assert float(s10['ai_clock_hz']) == 1000.0
    assert float(s10['ai_average_delay_s']) == pytest.approx(0.0045)
    assert float(s1['ai_average_delay_s']) == 0.0


# ------------------------------------------------------------------- deadlines
def test_a_read_stalling_three_periods_is_counted_and_logged_once(ros, probe_factory, capfd):
    # every read takes 3 periods: each sample's period overruns and the two windows after it
    # pass without a sample (skipped); the status counts them, one line says misses began
    rate = 100.0
    bridge = make(ros, rate_hz=rate, status_period=0.1, **{'fake.read_delay': 3.0 / rate})
    status: list[DiagnosticStatus] = []
    probe = probe_factory('daq_bridge', answer=lambda m: 1.0)
    probe.node.create_subscription(DiagnosticStatus, f'{NS}/daq_bridge/status',
                                   status.append, STATUS_QOS)
    assert ros.spin_until(lambda: len(status) >= 12 and len(probe.samples) >= 10, 30.0)
    bridge.stop()
    assert ros.spin_until(lambda: status[-1].message == 'stopped', 5.0)
    v = _numbers(status[-1])
    n = v['samples']
    assert v['overruns'] >= n - 1 and v['skipped'] >= 2 * (n - 1)
    assert v['periods'] == v['skipped'] + n - v['extra']
    assert v['on_time'] <= 1
    assert v['io_us_max_all'] >= 3e6 / rate
    # the window figures are per status period: the last window (up to the stop) may hold no
    # read at all (nan), so take the last report whose window had reads
    w = next(x for x in map(_numbers, reversed(status)) if math.isfinite(x['read_us_mean']))
    assert w['read_us_mean'] >= 3e6 / rate
    assert w['read_us_max'] >= w['read_us_mean'] >= w['write_us_mean']
    assert v['miss_episodes'] == 1.0
    err = capfd.readouterr().err
    assert err.count('deadline misses began') == 1, err


@pytest.mark.parametrize('exe, threads', [
    (['sim_plant', '-p', 'clock:=wall', '-p', 'wall_loop:=thread'], 'process'),
    (['sim_plant', '-p', 'clock:=wall', '-p', 'wall_loop:=thread'], 'loop'),
    (['daq_bridge', '-p', 'backend:=fake'], 'process'),
    (['pmsm_loop', '-p', 'clock:=wall'], 'process'),
], ids=['sim_plant-process', 'sim_plant-loop', 'daq_bridge-process', 'pmsm_loop-process'])
def test_rt_threads_take_the_policy(procs, exe, threads):
    # rt.threads process: every thread of the plant's process (the middleware's receive
    # threads and the executor take the commands in, and the command watchdog's clock with
    # them; in pmsm_loop the controller's too) at the loop's policy; loop: the loop thread
    # alone. Root here may set SCHED_FIFO; where it may not, the refusal is the test's subject.
    import os

    from pmsm_common.realtime import thread_name

    args = [exe[0], '--ros-args', '-r', '__ns:=/rtthreads', *exe[1:], '-p', 'rt.policy:=fifo',
            '-p', 'rt.priority:=5', '-p', f'rt.threads:={threads}']
    p = procs.start(args, name=f'{exe[0]}_{threads}')
    assert p.wait_for(r'loop thread: asked fifo/5|real-time settings: asked fifo/5', 60), \
        p.output()
    if 'refused' in p.output():
        pytest.skip('SCHED_FIFO refused here: ' + p.output()[-300:])
    if threads == 'process':
        # the process-wide policy is applied (and said) after the loop thread's line
        assert p.wait_for(r'rt\.threads process: ', 60), p.output()
    tids = [int(t) for t in os.listdir(f'/proc/{p.popen.pid}/task')]
    fifo = [t for t in tids if os.sched_getscheduler(t) == os.SCHED_FIFO]
    if threads == 'process':
        assert 'rt.threads process: fifo/5' in p.output(), p.output()
        # all but Fast DDS's asynchronous writer (it busy-retries a lock: realtime.py)
        asyn = [t for t in tids if thread_name(t, p.popen.pid).startswith('dds.asyn')]
        assert len(asyn) == 1 and 'left as they were: dds.asyn' in p.output(), p.output()
        assert len(tids) > 3 and fifo == [t for t in tids if t not in asyn], (tids, fifo)
        assert os.sched_getscheduler(asyn[0]) == os.SCHED_OTHER
    else:
        assert 'rt.threads process' not in p.output()
        assert len(fifo) == 1, (tids, fifo)
    assert p.stop() == 0, p.output()
