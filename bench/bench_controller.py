"""Benchmarks of pmsm_controller: the law, the fuzzy tuner, scikit-fuzzy side by side, numba
compile/load time, and the node's latency at 1 kHz with both rclpy executors.

``make bench BENCH_ARGS=controller`` (runs inside scripts/isolated: the latency part starts a
real ``fstpid_controller`` process and feeds it from this process).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from benchkit import VENV_BIN, CpuMeter, fig, main, percentile, start, stop, timed
from pmsm_common.drive import DRIVE
from pmsm_controller.fuzzy_numpy import fuzzy_multipliers_numpy
from pmsm_controller.rules import INPUT_LABELS, OUTPUT_LABELS, OUTPUTS, load_rules
from pmsm_controller.speed_controller import SpeedController

from pmsm_controller import fuzzy, law

TS = DRIVE.ts      # the loop period [s]


def bench_step(tables) -> dict:
    """One full FSTOPID step at batch 1 (fuzzy for three outputs plus PID)."""
    p = law.pack_params(0.05, 1.0, 0.001)
    o = law.pack_options('fstpid')
    s = law.init_state(1)
    t = np.empty((1, law.NT))
    h, xs, res = law.make_scratch()
    rng = np.random.default_rng(0)
    n = 20000
    r = np.full(n, 20.0 * np.pi)
    y = 20.0 * np.pi * (1 - np.exp(-np.arange(n) / 300.0)) + rng.normal(0, 0.5, n)
    args = (tables.in_mf, tables.out_mf, tables.rules)
    law.step_one(p[0], o[0], *args, r[0], y[0], TS, s[0], t[0], h, xs, res)
    dts = np.empty(n)
    pc = time.perf_counter_ns
    for k in range(n):
        t0 = pc()
        law.step_one(p[0], o[0], *args, r[k], y[k], TS, s[0], t[0], h, xs, res)
        dts[k] = pc() - t0
    dts *= 1e-3
    # In-jit cost: the same trace through trace_kernel (what the tuner's jitted loop pays).
    s2 = law.init_state(1)
    law.run_trace(p, o, tables, r[None, :100], y[None, :100], TS, s2)
    injit = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        law.run_trace(p, o, tables, r[None], y[None], TS, law.init_state(1))
        injit = min(injit, (time.perf_counter() - t0) / n * 1e6)
    # Plain numpy baseline of the same step.
    s3 = law.init_state(1)
    m = 2000
    nd = np.empty(m)
    for k in range(m):
        t0 = pc()
        _, s3, _ = law.step_numpy(p, o, tables, r[k], y[k], TS, s3)
        nd[k] = pc() - t0
    nd *= 1e-3
    pid = law.pack_options('pid')
    s4 = law.init_state(1)
    pd = np.empty(n)
    for k in range(n):
        t0 = pc()
        law.step_one(p[0], pid[0], *args, r[k], y[k], TS, s4[0], t[0], h, xs, res)
        pd[k] = pc() - t0
    pd *= 1e-3
    # The same samples through SpeedController.on_sample (what the node calls per sample:
    # dt from the stamps, the guards, then step_one).
    ctl = SpeedController({'kp': 0.05, 'ki': 1.0, 'kd': 0.001, 'mode': 'fstpid'},
                          tables=tables)
    ctl.on_reference(float(r[0]))
    ctl.on_sample(0.0, float(y[0]))
    sc = np.empty(n)
    for k in range(n):
        stamp, yk = (k + 1) * 1e-3, float(y[k])
        t0 = pc()
        ctl.on_sample(stamp, yk, 0.0)
        sc[k] = pc() - t0
    sc *= 1e-3
    return {
        'speed_controller_sample_us_p50': fig(percentile(sc, 50), 'us',
                                              'SpeedController.on_sample from Python (the '
                                              'node\'s per-sample call: dt and guards, then '
                                              'step_one), mode fstpid; compare '
                                              'fstpid_step_us_p50'),
        'fstpid_step_us_p50': fig(percentile(dts, 50), 'us', 'law.step_one from Python, batch 1, '
                                  'mode fstpid (3 exact centroids + PID), incl. dispatch; '
                                  'goal <= 10'),
        'fstpid_step_us_p99': fig(percentile(dts, 99), 'us', 'same, 99th percentile'),
        'fstpid_step_us_injit': fig(injit, 'us', 'mean per sample inside one jitted trace '
                                    '(trace_kernel, best of 5), what the tuner loop pays'),
        'fstpid_step_numpy_us_p50': fig(percentile(nd, 50), 'us', 'baseline: law.step_numpy, '
                                        'plain vectorized numpy, batch 1'),
        'pid_step_us_p50': fig(percentile(pd, 50), 'us', 'law.step_one from Python, mode pid'),
        'numba_over_numpy_step_speedup': fig(percentile(nd, 50) / percentile(dts, 50), 'x',
                                             'step_numpy p50 / step_one p50, batch 1'),
    }


def bench_fuzzy(tables) -> dict:
    rng = np.random.default_rng(1)
    B = 10_000
    en = rng.uniform(-1, 1, B)
    den = rng.uniform(-1, 1, B)
    out = np.empty((B, 3))
    fuzzy.fuzzy_kernel(tables.in_mf, tables.out_mf, tables.rules, en[:10], den[:10], out[:10])
    runs, _ = timed(lambda: fuzzy.fuzzy_kernel(tables.in_mf, tables.out_mf, tables.rules, en,
                                                den, out), 30)
    best = min(runs)
    nruns, ref = timed(lambda: fuzzy_multipliers_numpy(en, den, tables), 3)
    nbest = min(nruns)
    assert np.allclose(ref, out, atol=1e-12)
    # One evaluation at batch 1 from Python (for the scikit-fuzzy ratio).
    one = np.empty((1, 3))
    n = 5000
    ts = np.empty(n)
    for k in range(n):
        e1, d1 = en[k:k + 1], den[k:k + 1]
        t0 = time.perf_counter_ns()
        fuzzy.fuzzy_kernel(tables.in_mf, tables.out_mf, tables.rules, e1, d1, one)
        ts[k] = time.perf_counter_ns() - t0
    ts *= 1e-3
    return {
        'fuzzy_evals_per_s_batch10k': fig(B / best, '1/s', 'fuzzy_kernel, 3 outputs per '
                                          'eval, exact centroid, one thread, best of 30 '
                                          f'(load avg {os.getloadavg()[0]:.1f}); goal >= 1e6'),
        'fuzzy_evals_per_s_batch10k_median': fig(B / np.median(runs), '1/s', 'same, median '
                                                 'of the 30 runs'),
        'fuzzy_numpy_evals_per_s_batch10k': fig(B / nbest, '1/s', 'baseline: '
                                                'fuzzy_multipliers_numpy, same batch'),
        'fuzzy_eval_us_batch1': fig(percentile(ts, 50), 'us', 'fuzzy_kernel at batch 1 from '
                                    'Python (3 outputs), p50'),
    }


def bench_skfuzzy(tables, fuzzy_us: float) -> dict:
    import skfuzzy as fz
    from skfuzzy import control as ctrl

    ue = np.linspace(-1, 1, 201)
    e = ctrl.Antecedent(ue, 'e')
    de = ctrl.Antecedent(ue, 'de')
    for k, lab in enumerate(INPUT_LABELS):
        e[lab] = fz.trimf(ue, tables.in_mf[0, k])
        de[lab] = fz.trimf(ue, tables.in_mf[1, k])
    cons = []
    for o, name in enumerate(OUTPUTS):
        lo, hi = tables.universe[o]
        c = ctrl.Consequent(np.linspace(lo, hi, 1001), name, defuzzify_method='centroid')
        for k, lab in enumerate(OUTPUT_LABELS):
            c[lab] = fz.trimf(c.universe, tables.out_mf[o, k])
        cons.append(c)
    rules = [ctrl.Rule(e[INPUT_LABELS[i]] & de[INPUT_LABELS[j]],
                       tuple(cons[o][OUTPUT_LABELS[tables.rules[o, i, j]]] for o in range(3)))
             for i in range(7) for j in range(7)]
    sim = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=False)
    rng = np.random.default_rng(2)
    n = 20
    ts, diffs = [], []
    for _ in range(n):
        x, y = rng.uniform(-0.95, 0.95, 2)
        t0 = time.perf_counter()
        sim.input['e'] = x
        sim.input['de'] = y
        sim.compute()
        got = [sim.output[name] for name in OUTPUTS]
        ts.append(time.perf_counter() - t0)
        ours = fuzzy.fuzzy_multipliers([x], [y], tables)[0]
        diffs.append(np.max(np.abs(np.array(got) - ours) / np.diff(tables.universe)[:, 0]))
    sk_us = float(np.median(ts)) * 1e6
    return {
        'skfuzzy_eval_us': fig(sk_us, 'us', 'scikit-fuzzy 0.5 ControlSystemSimulation, same '
                               '49 rules, 3 outputs, inputs 201 pts, outputs 1001 pts, p50'),
        'skfuzzy_over_fstpid': fig(sk_us / fuzzy_us, 'x', 'skfuzzy_eval_us / '
                                   'fuzzy_eval_us_batch1'),
        'skfuzzy_max_rel_diff': fig(max(diffs), '1', 'max |skfuzzy - exact| / output range '
                                    'over the evaluated points (grid discretization)'),
    }


_LOAD = ('import time; t0 = time.perf_counter(); '
         'from pmsm_controller import law; from pmsm_controller.rules import load_rules; '
         't = load_rules(); '
         'law.step(law.pack_params(1., 1., 0.), law.pack_options("fstpid"), t, 1., 0., 1e-3, '
         'law.init_state(1)); print(time.perf_counter() - t0)')


def bench_numba_cache() -> dict:
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, PMSM_NUMBA_CACHE_DIR=d)
        cold = float(subprocess.run([sys.executable, '-c', _LOAD], env=env, check=True,
                                    capture_output=True, text=True).stdout)
        warm = float(subprocess.run([sys.executable, '-c', _LOAD], env=env, check=True,
                                    capture_output=True, text=True).stdout)
    return {
        'numba_compile_s': fig(cold, 's', 'import + first fstpid step, empty numba cache '
                               '(compiles the kernels)'),
        'numba_cache_load_s': fig(warm, 's', 'the same with the cache files present '
                                  '(pmsm_common.jit)'),
    }


def bench_latency(kind: str, seconds: float = 5.0, rate: float = DRIVE.rate_hz,
                  feeder: str = 'single') -> dict:
    """A real fstpid_controller process fed at ``rate`` Hz by this process."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Float64MultiArray

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE)
    argv = [str(VENV_BIN / 'fstpid_controller'), '--ros-args', '-r', '__ns:=/bench', '-p',
            f'executor:={kind}', '-p', 'state_decimation:=1000', '-p', 'mode:=fstpid', '-p',
            'stale_timeout:=5.0']
    proc = start(argv)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = Node('bench_feeder', namespace='/bench', context=ctx)
    ex = (EventsExecutor(context=ctx) if feeder == 'events'
          else SingleThreadedExecutor(context=ctx))
    ex.add_node(node)
    n = int(seconds * rate)
    send = np.zeros(n, dtype=np.int64)
    recv = np.zeros(n, dtype=np.int64)
    windows = []   # (p50, p99) of the node's own latency over each 1000-sample window
    got = [0]
    pub = node.create_publisher(JointState, 'speed', qos)
    ref = node.create_publisher(Float64, 'speed_reference', qos)

    cur = [0]

    def on_cmd(_m):
        if 0 <= cur[0] < n:
            recv[cur[0]] = time.perf_counter_ns()
        got[0] += 1

    def on_state(m):
        names = m.layout.dim[0].label.split(',')
        d = dict(zip(names, m.data, strict=True))
        if np.isfinite(d['t']) and d['t'] > 0.0:
            windows.append((d['latency_us_p50'], d['latency_us_p99']))

    node.create_subscription(Float64, 'voltage_command', on_cmd, qos)
    node.create_subscription(Float64MultiArray, 'fstpid_controller/state', on_state, qos)
    def spin_until(t_end: float) -> None:
        # Serve incoming messages until t_end (perf_counter) -- this also paces the feed.
        while True:
            rest = t_end - time.perf_counter()
            if rest <= 0.0:
                return
            ex.spin_once(timeout_sec=rest)

    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and (pub.get_subscription_count() == 0 or
                                               node.count_publishers('voltage_command') == 0):
            spin_until(time.perf_counter() + 0.05)
        ref.publish(Float64(data=20.0 * np.pi))
        spin_until(time.perf_counter() + 0.2)
        msg = JointState()
        msg.name = ['motor']
        period = 1.0 / rate
        meter = CpuMeter(proc.pid)
        t_start = time.perf_counter()
        for k in range(n):
            # Paced at most at `rate`; each sample waits for its command (ping-pong, as in
            # the lockstep loop), so command k is the answer to sample k.
            spin_until(t_start + k * period)
            t = k * period
            msg.header.stamp.sec = int(t)
            msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9))
            msg.velocity = [20.0 * np.pi * (1 - np.exp(-t / 0.05))]
            want = got[0] + 1
            cur[0] = k
            send[k] = time.perf_counter_ns()
            pub.publish(msg)
            t_end = time.perf_counter() + 0.1
            while got[0] < want and time.perf_counter() < t_end:
                ex.spin_once(timeout_sec=t_end - time.perf_counter())
            if got[0] < want:
                recv[k] = -1
        wall = time.perf_counter() - t_start
        cpu = meter.percent()
        spin_until(time.perf_counter() + 0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        stop(proc, 10)
    ok = recv > 0
    rt = (recv[ok] - send[ok]) * 1e-3
    win = np.array(windows) if windows else np.full((1, 2), np.nan)
    load = os.getloadavg()[0]
    sfx = '' if kind == 'events' else '_single'
    name = 'EventsExecutor' if kind == 'events' else 'SingleThreadedExecutor'
    return {
        f'controller_latency_us_p50{sfx}': fig(np.median(win[:, 0]), 'us', f'{name}, 1 kHz, '
                                               'inside the node: speed callback entry to '
                                               'command publish() return (~/state, median '
                                               f'of {len(windows)} 1000-sample windows); '
                                               f'load avg {load:.1f} on {os.cpu_count()} '
                                               'cpus'),
        f'controller_latency_us_p99{sfx}': fig(np.median(win[:, 1]), 'us', 'same, p99'),
        f'controller_roundtrip_us_p50{sfx}': fig(percentile(rt, 50), 'us', f'{name}: feeder '
                                                 'publish -> its command received (2 hops, '
                                                 'feeder in Python, ping-pong)'),
        f'controller_roundtrip_us_p99{sfx}': fig(percentile(rt, 99), 'us', 'same, p99'),
        f'controller_within_1ms_pct{sfx}': fig(100.0 * np.mean(rt < 1000.0), '%',
                                               'round trips under 1 ms'),
        f'controller_cpu_pct{sfx}': fig(cpu, '%', f'controller process CPU, {name}, 1 kHz, '
                                        'fstpid'),
        f'controller_commands_missing{sfx}': fig(n - ok.sum(), '1', f'of {n} samples, no '
                                                 'answer within 100 ms'),
        f'controller_rate_hz{sfx}': fig(n / wall, 'Hz', 'achieved ping-pong rate (goal 1000)'),
    }


def run() -> dict:
    tables = load_rules()
    out = {}
    out.update(bench_step(tables))
    out.update(bench_fuzzy(tables))
    out.update(bench_skfuzzy(tables, out['fuzzy_eval_us_batch1']['value']))
    out.update(bench_numba_cache())
    if os.environ.get('PMSM_IN_NETNS') == '1':
        out.update(bench_latency('events'))
        out.update(bench_latency('single'))
    return out


if __name__ == '__main__':
    main(run)
