"""Identification figures: all four structures fitted on 8,000 samples, against a naive
baseline (least_squares on raw coefficients, each evaluation simulated by scipy.signal.lsim).

Data: an 8 s chirp (eq. 1, 0.2..60 Hz, 2.5 +- 2 V) at 1 kHz on the Table 1 plant, 12-bit
DAC/ADC quantization and 10 mV (speed-volt) noise, as in the acceptance test.
"""

from __future__ import annotations

import json
import os
import tempfile
import time

import numpy as np
import scipy.optimize
import scipy.signal
from benchkit import CONFIG, VENV_BIN, median_time, percentile, start, stop
from pmsm_common.drive import DRIVE

from pmsm_identification import excitation, families, nls, synthetic

TS = DRIVE.ts
STRUCTS = families.DEFAULT


def _data():
    num, den = synthetic.table1_tf()
    u = excitation.chirp(excitation.ChirpSpec(duration=8.0), TS)
    y = synthetic.measure(num, den, u, TS, noise_v=0.01, rng=np.random.default_rng(1))
    return u, y


def _lsim_fit(u, y, st, x0_num, x0_den, max_nfev=300):
    """Naive output-error fit: raw coefficients, lsim (ZOH) per evaluation, 'trf'."""
    t = np.arange(u.size) * TS
    nn = st.n_zeros + 1
    u0 = u[0]

    def resid(p):
        num, den = p[:nn], np.concatenate([[1.0], p[nn:]])
        try:
            _, yy, _ = scipy.signal.lsim((num, den), u - u0, t, interp=False)
        except (ValueError, np.linalg.LinAlgError):
            return np.full_like(y, 1e6)
        r = yy + num[-1] / den[-1] * u0 - y
        return r if np.all(np.isfinite(r)) else np.full_like(y, 1e6)

    x0 = np.concatenate([x0_num, x0_den[1:]])
    res = scipy.optimize.least_squares(resid, x0, method='trf', max_nfev=max_nfev)
    return res


def _spawn(argv: list[str]):
    return start([str(VENV_BIN / argv[0]), *argv[1:]], env=dict(os.environ))


def _ros(events: bool = False):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    ex = EventsExecutor(context=ctx) if events else SingleThreadedExecutor(context=ctx)
    return rclpy, ctx, ex


def bench_answer(executor: str = 'events', chirp_s: float = 3.0) -> dict:
    """A real ``identification`` process driven by a lockstep plant in this process.

    The feeder publishes speed sample k (Table 1 model, stamp k Ts), waits for the one command
    answering it (at most 0.1 s), applies it and publishes k+1 at once: the round trip feeder
    publish -> command received (2 hops) is the node's answer time as a lockstep plant sees it
    (the same measure as controller_roundtrip_us).
    """
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from std_srvs.srv import Trigger

    from pmsm_identification import lti

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE)
    tmp = tempfile.mkdtemp(prefix='bench_ident_')
    proc = _spawn(['identification', '--ros-args', '-r', '__ns:=/bench',
                   '--params-file', str(CONFIG / 'identification.yaml'),
                   '-p', f'executor:={executor}',
                   '-p', f'model_path:={tmp}/m.yaml', '-p', 'figures:=false',
                   '-p', f'chirp.duration:={chirp_s}', '-p', 'validation.duration:=1.0',
                   '-p', 'settle_time:=0.3', '-p', 'service_timeout:=0.2'])
    rclpy, ctx, ex = _ros(events=True)   # the cheaper executor, as sim_plant runs
    node = Node('bench_plant', namespace='/bench', context=ctx)
    ex.add_node(node)
    model = lti.discretize(*synthetic.table1_tf(), TS)
    x = model.initial_state(1)
    got = []
    node.create_subscription(Float64, 'voltage_command', lambda m: got.append(m.data), qos)
    pub = node.create_publisher(JointState, 'speed', qos)
    cli = node.create_client(Trigger, 'identification/identify')
    rt = []
    answered = []
    try:
        deadline = time.monotonic() + 60.0
        while not cli.service_is_ready() or pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError('identification did not come up')
            ex.spin_once(timeout_sec=0.05)
        fut = cli.call_async(Trigger.Request())
        msg = JointState()
        msg.name = ['motor']
        k = 0
        u = 0.0
        t_run = time.perf_counter()
        while not fut.done():
            t = k * TS
            msg.header.stamp.sec = int(t)
            msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9))
            msg.velocity = [float((x @ model.cd)[0])]
            n0 = len(got)
            t0 = time.perf_counter_ns()
            pub.publish(msg)
            t_end = time.perf_counter() + 0.1
            while len(got) == n0 and not fut.done() and time.perf_counter() < t_end:
                ex.spin_once(timeout_sec=t_end - time.perf_counter())
            if len(got) > n0:
                rt.append((time.perf_counter_ns() - t0) * 1e-3)
                u = got[-1]
            answered.append(len(got) > n0)
            _, x = model.step(x, np.array([u]))
            k += 1
            if time.perf_counter() - t_run > 300.0:
                raise RuntimeError('identify did not finish')
        res = fut.result()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        stop(proc, 10)
    if not res.success:
        raise RuntimeError(f'identify failed: {res.message}')
    a = np.flatnonzero(answered)
    # unanswered samples between the first and the last answer (the resync sample before the
    # first experiment is left unanswered on purpose and comes before the first answer)
    missing = int(a[-1] - a[0] + 1 - a.size) if a.size else 0
    return {'rt': np.asarray(rt), 'missing': missing, 'samples': k}


def bench_service(executor: str = 'events') -> dict:
    """Wall time of a whole ~/identify (default parameters) on a lockstep sim_plant process."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    ns = ['--ros-args', '-r', '__ns:=/bench']
    tmp = tempfile.mkdtemp(prefix='bench_ident_')
    plant = _spawn(['sim_plant', *ns, '--params-file', str(CONFIG / 'sim_plant.yaml'),
                    '-p', 'clock:=lockstep', '-p', 'noise_std:=0.01'])
    ctrl = _spawn(['fstpid_controller', *ns, '--params-file',
                   str(CONFIG / 'fstpid_controller.yaml')])
    ident = _spawn(['identification', *ns, '--params-file',
                    str(CONFIG / 'identification.yaml'), '-p', f'model_path:={tmp}/m.yaml',
                    '-p', f'executor:={executor}'])
    rclpy, ctx, ex = _ros()
    node = Node('bench_caller', namespace='/bench', context=ctx)
    ex.add_node(node)
    cli = node.create_client(Trigger, 'identification/identify')
    ctrl_cli = node.create_client(GetParameters, 'fstpid_controller/get_parameters')
    try:
        deadline = time.monotonic() + 60.0
        while (not cli.service_is_ready() or node.count_publishers('speed') == 0
               or not ctrl_cli.service_is_ready()):
            if time.monotonic() > deadline:
                raise RuntimeError('identification or sim_plant did not come up')
            ex.spin_once(timeout_sec=0.05)
        t0 = time.perf_counter()
        fut = cli.call_async(Trigger.Request())
        while not fut.done() and time.perf_counter() - t0 < 600.0:
            ex.spin_once(timeout_sec=0.1)
        wall = time.perf_counter() - t0
        res = fut.result()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        stop(ident, 10)
        stop(ctrl, 10)
        stop(plant, 10)
    if res is None or not res.success:
        raise RuntimeError(f'identify failed: {res.message if res else "no answer"}')
    return {'wall': wall, 'out': json.loads(res.message)}


def bench_node() -> dict:
    load = os.getloadavg()[0]
    out = {}
    for kind, sfx in (('events', ''), ('single', '_single')):
        a = bench_answer(kind)
        name = 'EventsExecutor' if kind == 'events' else 'SingleThreadedExecutor'
        out[f'identification_answer_us_p50{sfx}'] = {
            'value': percentile(a['rt'], 50), 'unit': 'us',
            'note': f'identification node ({name}) answering a lockstep plant in the bench '
                    f'process (EventsExecutor): speed publish -> its command received, '
                    f'{a["rt"].size} samples (3 s chirp + 3 x 1 s validation); load avg '
                    f'{load:.1f}'}
        out[f'identification_answer_us_p99{sfx}'] = {
            'value': percentile(a['rt'], 99), 'unit': 'us', 'note': 'same, p99'}
        out[f'identification_answer_missing{sfx}'] = {
            'value': a['missing'], 'unit': '1',
            'note': 'samples between the first and the last answer not answered within 0.1 s'}
    for kind, sfx in (('events', ''), ('single', '_single')):
        s = bench_service(kind)
        o = s['out']
        out[f'identify_service_s{sfx}'] = {
            'value': s['wall'], 'unit': 's',
            'note': f'whole ~/identify, default parameters (8 s chirp, 3 x 2 s validation, '
                    f'1 s settles = 18000 samples), lockstep sim_plant and fstpid_controller '
                    f'processes, '
                    f'{kind} executor, figures on; best {o["best"]}, '
                    f'mean fit {o["mean_fit_percent"][o["best"]]:.1f} %'}
    return out


def run() -> dict:
    u, y = _data()
    t_fast, models = median_time(lambda: nls.fit_all(u, y, TS, STRUCTS), 3)
    p2 = next(m for m in models if m.name == 'p2')
    k = p2.num[0] / DRIVE.speed_per_volt
    b, c = p2.den[1], p2.den[2]
    # baseline: same starting model for each structure (the ARX start of nls), lsim per eval
    starts = []
    for s in STRUCTS:
        st = nls.parse_structure(s)
        th, tau = nls._starts(st, u, y, TS, [])[0]
        n0, d0 = nls._tf_from_theta(th, st, tau, TS)
        starts.append((st, n0[-(st.n_zeros + 1):], d0))

    def baseline():
        return [_lsim_fit(u, y, st, n0, d0) for st, n0, d0 in starts]

    t_base, base = median_time(baseline, 1)
    nfev_base = sum(r.nfev for r in base)
    base_p2 = base[1].x
    # one simulation of 8,000 samples each way
    num, den = p2.num, p2.den
    t_sim, _ = median_time(lambda: [nls.simulate_tf(num, den, TS, u) for _ in range(100)], 3)
    tt = np.arange(u.size) * TS
    t_lsim, _ = median_time(lambda: [scipy.signal.lsim((num, den), u, tt, interp=False)
                                  for _ in range(10)], 3)
    out = bench_node() if os.environ.get('PMSM_IN_NETNS') == '1' else {}
    return out | {
        'identify_s_8k_all_structures': {
            'value': t_fast, 'unit': 's',
            'note': 'nls.fit_all p1,p2,p2z1,p3 on 8000 samples (ZOH+lfilter, log-pole '
                    'parameters, LM), median of 3; goal <= 2 s'},
        'identify_s_8k_baseline_lsim': {
            'value': t_base, 'unit': 's',
            'note': f'naive: raw coefficients, least_squares trf, scipy.signal.lsim per '
                    f'evaluation, same starts, max_nfev 300 each ({nfev_base} evals)'},
        'identify_speedup_vs_lsim': {
            'value': t_base / t_fast, 'unit': 'x', 'note': 'baseline / fit_all'},
        'identify_p2_k_rel_err_pct': {
            'value': 100 * abs(k / DRIVE.model.num[0] - 1), 'unit': '%',
            'note': 'Table 1 k recovered from noisy 12-bit chirp data (acceptance <= 0.5)'},
        'identify_p2_b_rel_err_pct': {
            'value': 100 * abs(b / DRIVE.model.den[1] - 1), 'unit': '%',
            'note': 'Table 1 b, same data'},
        'identify_p2_c_rel_err_pct': {
            'value': 100 * abs(c / DRIVE.model.den[2] - 1), 'unit': '%',
            'note': 'Table 1 c, same data'},
        'identify_baseline_p2_b_rel_err_pct': {
            'value': 100 * abs(base_p2[1] / DRIVE.model.den[1] - 1), 'unit': '%',
            'note': 'b from the naive lsim baseline after its budget'},
        'identify_sim_us_8k_lfilter': {
            'value': 1e6 * t_sim / 100, 'unit': 'us',
            'note': 'one 8000-sample model response: zoh_tf + lfilter'},
        'identify_sim_us_8k_lsim': {
            'value': 1e6 * t_lsim / 10, 'unit': 'us',
            'note': 'the same response with scipy.signal.lsim (baseline)'},
    }
