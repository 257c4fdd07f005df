"""Plant figures: the core's step cost and batch throughput (with scipy baselines side by side),
and the sim_plant node's achieved period at 1 kHz in wall mode for each executor and loop.

Run: ``make bench BENCH_ARGS=plant`` (inside scripts/isolated: it starts ROS nodes).
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import scipy.signal
from benchkit import VENV_BIN, CpuMeter, best_time, main, start, stop

NODE_SECONDS = float(os.environ.get('PMSM_BENCH_NODE_SECONDS', '10'))


def core_figures() -> dict:
    from pmsm_common.drive import DRIVE
    from pmsm_daq_bridge.plant import Plant

    num, den, ts = DRIVE.model.num, DRIVE.model.den, DRIVE.ts
    p = Plant()
    rng = np.random.default_rng(0)
    steps = 20000

    def node_like():
        x = p.initial_state(1)
        u = np.array([1.0])
        for _ in range(steps):
            s, x, _, _ = p.step(x, u, 0.0, rng)

    t_step = best_time(node_like, 3) / steps

    def node_path():
        x = [0.0] * p.nx
        for _ in range(steps):
            a, _ = p.command_scalar(1.0)
            p.measure_scalar(x, a, rng)
            x = p.advance_scalar(x, a)

    t_scalar = best_time(node_path, 3) / steps
    b, n = 1000, 2000
    u = np.random.default_rng(1).uniform(*DRIVE.u_range, size=(b, n))
    t_batch = best_time(lambda: p.simulate(u), 3)
    ideal = Plant(profile=None, speed_per_volt=1.0)
    t_ideal = best_time(lambda: ideal.simulate(u), 3)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', scipy.signal.BadCoefficients)
        a_, b_, c_, d_ = scipy.signal.tf2ss(num, den)
        sysd = scipy.signal.cont2discrete((a_, b_, c_, d_), ts, method='zoh')

    def dlsim_all():
        for i in range(b):
            scipy.signal.dlsim(sysd, u[i])

    t_dlsim = best_time(dlsim_all, 1)
    dnum, dden, _ = scipy.signal.cont2discrete((num, den), ts, method='zoh')
    t_lfilter = best_time(lambda: scipy.signal.lfilter(dnum.ravel(), dden, u, axis=1), 3)
    # same numbers: the ideal plant against dlsim on a few rows
    ref = np.stack([scipy.signal.dlsim(sysd, u[i])[1].ravel() for i in range(3)])
    err = float(np.max(np.abs(ideal.simulate(u[:3]).speed - ref)))
    samples = b * n
    return {
        'plant_step_us_batch1': {
            'value': t_step * 1e6, 'unit': 'us',
            'note': f'Plant.step (numpy), batch 1, USB-6008 profile and noise on; best of 3 '
                    f'x 20000 steps; the float path sim_plant runs (same bits): '
                    f'{t_scalar * 1e6:.1f} us'},
        'plant_step_us_batch1_float_path': {
            'value': t_scalar * 1e6, 'unit': 'us',
            'note': 'command_scalar + measure_scalar + advance_scalar (what sim_plant runs per '
                    'sample), noise on'},
        'plant_samples_per_s_batch1000': {
            'value': samples / t_batch, 'unit': 'samples/s',
            'note': f'Plant.simulate (1000, 2000), USB-6008 profile; ideal converters '
                    f'{samples / t_ideal:.3g}/s; baselines same samples: scipy dlsim per row '
                    f'{samples / t_dlsim:.3g}/s, lfilter on the discrete tf (no state, no '
                    f'converters) {samples / t_lfilter:.3g}/s; max |ideal - dlsim| '
                    f'{err:.1e} V'},
        'plant_samples_per_s_batch1000_dlsim': {
            'value': samples / t_dlsim, 'unit': 'samples/s',
            'note': 'baseline: scipy.signal.dlsim, one row at a time, same 1000 x 2000 inputs'},
    }


LISTENER = r'''
import sys, time, json
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.experimental import EventsExecutor
from diagnostic_msgs.msg import DiagnosticStatus
from pmsm_daq_bridge.ros_status import STATUS_LOG_QOS, status_values
from sensor_msgs.msg import JointState
secs = float(sys.argv[1])
rclpy.init()
node = rclpy.create_node('bench_listener', namespace='/pmsm')
rx, st, status = [], [], []
def cb(m):
    rx.append(time.monotonic_ns())
    st.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
node.create_subscription(JointState, 'speed', cb,
                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
node.create_subscription(DiagnosticStatus, 'sim_plant/status',
                         lambda m: status.append(status_values(m)), STATUS_LOG_QOS)
ex = EventsExecutor()
ex.add_node(node)
t_warm = t_end = None
while rclpy.ok():
    ex.spin_once(timeout_sec=0.05)
    if rx and t_warm is None:
        t_warm = time.monotonic() + 1.0          # warm-up: one second of samples
    if t_warm is not None and t_end is None and time.monotonic() > t_warm:
        rx.clear(); st.clear(); status.clear()
        t_end = time.monotonic() + secs
        print('measuring', flush=True)  # then one JSON line
    if t_end is not None and time.monotonic() > t_end:
        break
json.dump({'rx': rx, 'st': st, 'status': status}, sys.stdout)
'''


def node_period(executor: str, loop: str, seconds: float = NODE_SECONDS,
                extra: tuple[str, ...] = (), rate_hz: float = 1000.0) -> dict:
    """Periods [us] of sim_plant at ``rate_hz`` on the wall clock from sample stamps and
    receive times, and the plant's own deadline account over the same seconds (``extra``:
    more ``--ros-args``, e.g. ``('-p', 'model:=physical')``).

    Returns ``n`` (samples), ``cpu`` (% of a core), ``st``/``rx`` (p50, p99, max of the
    stamp and receive periods [us]), ``late`` (% of stamp periods over 1.1 periods),
    ``on_time`` (% of the plant's periods on time, from its ``~/status``: the difference of
    the first and the last report of the measured seconds), ``account`` (those reports'
    differences: periods, on_time, late, overruns, skipped), ``io_us_p99`` (the worst
    report window's p99 of the period's own work), ``misses`` (the periods missed, as the
    reports list them) and ``load`` (1-minute load average at the end)."""
    import json

    env = dict(os.environ, PYTHONUNBUFFERED='1')
    plant = start(
        [str(VENV_BIN / 'sim_plant'), '--ros-args', '-r', '__ns:=/pmsm', '-p',
         f'executor:={executor}', '-p', f'wall_loop:={loop}', '-p', f'rate_hz:={rate_hz}',
         *extra, '--log-level', 'warn'],
        env=env)
    try:
        lis = subprocess.Popen([sys.executable, '-c', LISTENER, str(seconds)], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        first = lis.stdout.readline()  # 'measuring' after one second of warm-up
        if not first.startswith('measuring'):
            raise RuntimeError(f'listener failed: {first!r} {lis.stderr.read()[-2000:]}')
        meter = CpuMeter(plant.pid)
        out, err = lis.communicate(timeout=seconds + 60)
        cpu = meter.percent()
    finally:
        stop(plant, 10)
    load = os.getloadavg()[0]
    d = json.loads(out)
    period_us = 1e6 / rate_hz
    st = np.diff(np.array(d['st'], dtype=np.int64)) / 1e3
    rx = np.diff(np.array(d['rx'], dtype=np.int64)) / 1e3
    reports = [r for r in d['status'] if 'periods' in r]
    keys = ('periods', 'on_time', 'late', 'overruns', 'skipped')
    account = ({k: int(reports[-1][k]) - int(reports[0][k]) for k in keys}
               if len(reports) >= 2 else {})
    windows = [float(r['io_us_p99']) for r in reports[1:] if 'io_us_p99' in r
               and float(r.get('io_window_periods', 0)) > 0]
    misses = [x for r in reports[1:] for x in r.get('misses', '').split('; ') if x]
    return {'n': int(st.size + 1), 'cpu': cpu,
            'st': np.percentile(st, [50, 99, 100]), 'rx': np.percentile(rx, [50, 99, 100]),
            'late': float(np.mean(st > 1.1 * period_us) * 100.0), 'load': load,
            'on_time': (100.0 * account['on_time'] / account['periods']
                        if account.get('periods') else float('nan')),
            'account': account, 'io_us_p99': max(windows) if windows else float('nan'),
            'misses': misses}


SLEEPER = r'''
import ctypes, json, os, sys, time
rate, secs, fifo = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3] == '1'
if fifo:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
    except OSError:
        fifo = False
ctypes.CDLL(None).prctl(29, 1, 0, 0, 0)          # PR_SET_TIMERSLACK 1 ns
T = int(round(1e9 / rate))
n = int(secs * rate)                             # the nominal windows
t = time.monotonic_ns()
k = on_time = within = worst = 0
while k < n:
    t += T
    k += 1
    d = t - time.monotonic_ns()
    if d > 0:
        time.sleep(d * 1e-9)
    late = time.monotonic_ns() - t
    worst = max(worst, late)
    if late <= T // 2:
        on_time += 1
    if late < T:
        within += 1
    else:
        t += (late // T) * T                     # the windows it slept through: missed
        k += late // T
print(json.dumps({'on_time': 100.0 * on_time / n, 'within_period': 100.0 * within / n,
                  'worst_us': worst / 1e3, 'fifo': fifo}))
'''


def sleeper_on_time(rate_hz: float, seconds: float, fifo: bool) -> dict:
    """The machine's own limit beside a node figure: a bare Python process sleeping to
    absolute deadlines at ``rate_hz`` (SCHED_FIFO 70 with ``fifo`` where allowed), no ROS, no
    work: ``on_time`` (% of its periods it woke within half a period of the deadline; a
    period it slept through counts as missed), ``within_period`` (% woken within the period),
    ``worst_us``, ``fifo`` (what it got)."""
    import json

    out = subprocess.run([sys.executable, '-c', SLEEPER, str(rate_hz), str(seconds),
                          '1' if fifo else '0'], capture_output=True, text=True,
                         timeout=seconds + 30)
    return json.loads(out.stdout)


def run() -> dict:
    figs = core_figures()
    results = {}
    for ex, loop in [('events', 'thread'), ('single', 'thread'), ('events', 'timer'),
                     ('single', 'timer')]:
        results[(ex, loop)] = node_period(ex, loop)
    for (ex, loop), r in results.items():
        tag = f'{ex}_{loop}'
        figs[f'sim_plant_period_us_p99_{tag}'] = {
            'value': float(r['st'][1]), 'unit': 'us',
            'note': f'executor={ex} wall_loop={loop}: stamp periods p50 {r["st"][0]:.0f} / '
                    f'max {r["st"][2]:.0f} us, receive p99 {r["rx"][1]:.0f} us, '
                    f'{r["late"]:.2f}% > 1.1 ms, node CPU {r["cpu"]:.0f}% of a core, '
                    f'{r["n"]} samples, load average {r["load"]:.1f} on {os.cpu_count()} '
                    f'cores'}
    from pmsm_daq_bridge.sim_plant_node import DEFAULT_EXECUTOR, DEFAULT_WALL_LOOP

    default = results[(DEFAULT_EXECUTOR, DEFAULT_WALL_LOOP)]
    for q, i in (('p50', 0), ('p99', 1), ('max', 2)):
        figs[f'sim_plant_period_us_{q}'] = {
            'value': float(default['st'][i]), 'unit': 'us',
            'note': f'sim_plant 1 kHz wall, defaults (executor={DEFAULT_EXECUTOR}, '
                    f'wall_loop={DEFAULT_WALL_LOOP}): period between sample stamps over '
                    f'{NODE_SECONDS:g} s; from receive times {default["rx"][i]:.0f} us; load '
                    f'average {default["load"]:.1f}'}
    figs['sim_plant_cpu_percent'] = {
        'value': default['cpu'], 'unit': '%',
        'note': 'sim_plant process CPU at 1 kHz wall (defaults), % of one core'}
    return figs


if __name__ == '__main__':
    main(run)
