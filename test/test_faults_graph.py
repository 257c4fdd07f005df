"""Faults injected on the running graph (real processes, wall clock), and what must happen.

* controller SIGKILL -> the plant's command watchdog applies 0 V within ``command_timeout``
  of the last command; a restarted controller resumes from rest (first command bounded by
  the proportional kick, no wound-up integral, no rail);
* plant SIGKILL -> the controller flags stale and commands 0 V; the recorder keeps recording;
* recorder SIGKILL -> ``pmsm bag-recover`` gives a valid bag up to the last closed chunk;
* DAQ (fake backend) raising mid-run -> 0 V, the error on ``~/status`` and the log, reconnect;
* identification / tune killed half-way -> the controller keeps its gains, the plant ends at
  0 V.

Times are measured by a probe node (receive times, monotonic clock). The tolerance on the
watchdog times is two plant periods plus 50 ms of scheduling on this loaded 2-core machine.
"""

from __future__ import annotations

import re
import signal
import sys
import time
from pathlib import Path

import pytest
from pmsm_common.drive import DRIVE

sys.path.insert(0, str(Path(__file__).parent))
from stress_kit import QOS, U_MAX, U_MIN, GraphProbe, pmsm_cli  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

CONFIG = Path(__file__).resolve().parent.parent / 'src' / 'pmsm_bringup' / 'config'
KP, KI = 0.05, 1.0              # the controller's defaults: stable on the Table 1 plant
COMMAND_TIMEOUT = 0.1           # s, sim_plant default
STALE_TIMEOUT = 0.1             # s, controller default
SLACK = 2 * DRIVE.ts + 0.05     # two loop periods + scheduling [s]
TABLE1_RAD, TABLE1_DEN = DRIVE.model_rad()   # rad/s per V


def start(procs, exe: str, *params: str, name: str | None = None):
    """Start a graph node as ``pmsm launch`` does: namespace /pmsm, its config file."""
    node = name or exe
    cfg = CONFIG / f'{node}.yaml'
    args = [exe, '--ros-args', '-r', '__ns:=/pmsm', '-r', f'__node:={node}']
    if cfg.exists():
        args += ['--params-file', str(cfg)]
    for p in params:
        args += ['-p', p]
    return procs.start(args, name=node)


@pytest.fixture
def probe():
    p = GraphProbe()
    yield p
    p.close()


def _running(probe: GraphProbe, ref: float = 20.0, settle: float = 1.0) -> None:
    w = probe.watch
    assert probe.spin_until(lambda: len(w.commands) > 50 and len(w.applied) > 50, 40.0), \
        'the loop did not start'
    set_reference(probe, ref)
    probe.spin_for(settle)
    assert probe.spin_until(lambda: near(w, ref), 10.0), \
        f'loop not at the reference: {[v for _, _, v in w.speeds[-5:]]}'


def near(w, ref: float, n: int = 100) -> bool:
    """The last ``n`` speed samples all within 20 % of ``ref``."""
    y = [v for _, _, v in w.speeds[-n:]]
    return len(y) == n and all(abs(v - ref) < 0.2 * abs(ref) for v in y)


def set_reference(probe: GraphProbe, ref: float, timeout: float = 10.0) -> None:
    """Publish ``ref`` until the controller's ~/state shows it (it is not latched)."""
    w = probe.watch
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        n = len(w.states)
        probe.pub_ref.publish(_f(ref))
        if probe.spin_until(lambda n=n: any(s.get('reference') == ref
                                            for _, s in w.states[n:]), 0.3):
            return
    raise AssertionError(f'the controller never showed the reference {ref}')


def _f(v: float):
    from std_msgs.msg import Float64

    return Float64(data=float(v))


def logged_after(proc, text: str, t_wall: float, timeout: float = 3.0) -> float | None:
    """Wall time [s] of the first log line containing ``text`` stamped after ``t_wall``."""
    rx = re.compile(r'\[(?:INFO|WARN|ERROR)\] \[(\d+\.\d+)\] \[[^\]]+\]: ' + re.escape(text))
    deadline = time.monotonic() + timeout
    while True:
        hits = [float(m[1]) for m in rx.finditer(proc.output()) if float(m[1]) > t_wall]
        if hits or time.monotonic() > deadline:
            return hits[0] if hits else None
        time.sleep(0.05)


def watchdog_delay(probe, plant, t_kill: float, t_kill_wall: float) -> float:
    """Kill -> the plant's watchdog applying 0 V, from the plant's own log stamp [s]; also
    checks that the probe saw the 0 V. Only the plant's stamp times it: the probe's receive
    time is when this process got to it (seen 1.6 s late with both cores busy)."""
    w = probe.watch
    assert probe.spin_until(lambda: _first_zero_after(w.applied, t_kill) is not None, 10.0), \
        plant.output()[-1000:]
    t_log = logged_after(plant, 'no valid voltage_command', t_kill_wall)
    assert t_log is not None, plant.output()[-1000:]
    return t_log - t_kill_wall


def _first_zero_after(series, t: float):
    return next(((ti, v) for ti, v in series if ti > t and v == 0.0), None)


def test_controller_sigkill_watchdog_then_bumpless_restart(procs, probe):
    plant = start(procs, 'sim_plant', 'clock:=wall')
    ctl = start(procs, 'fstpid_controller', 'mode:=pid')
    w = probe.watch
    _running(probe)
    t_kill, t_kill_wall = time.monotonic(), time.time()
    ctl.signal(signal.SIGKILL)
    # the last command left before the kill, so kill -> 0 V bounds the watchdog's delay
    delay = watchdog_delay(probe, plant, t_kill, t_kill_wall)
    assert delay <= COMMAND_TIMEOUT + SLACK, delay
    t_zero, _ = _first_zero_after(w.applied, t_kill)
    probe.spin_for(0.5)
    assert all(v == 0.0 for t, v in w.applied if t > t_zero), 'output left 0 V while unanswered'
    # restart: from rest, no jump beyond the proportional kick of a fresh law
    n_cmd = len(w.commands)
    t_restart = time.monotonic()
    start(procs, 'fstpid_controller', 'mode:=pid', name='fstpid_controller')
    assert probe.spin_until(lambda: len(w.commands) > n_cmd + 20, 40.0), 'no restart'
    # a new process starts with reference 0 (the topic is not latched): 0 V until told
    assert all(v == 0.0 for _, v in w.commands[n_cmd:])
    n_cmd = len(w.commands)
    set_reference(probe, 20.0)
    assert probe.spin_until(lambda: len(w.commands) > n_cmd + 200, 10.0)
    first = [v for _, v in w.commands[n_cmd:n_cmd + 200]]
    y0 = max((abs(v) for t, _, v in w.speeds if t_restart < t), default=0.0)
    kick = (KP + KI * 1e-3) * (20.0 + y0)
    assert 0.0 <= first[0] <= kick + 1e-9, (first[0], kick)
    assert 0.0 < max(first) < U_MAX           # it does resume, and not from a wound-up rail
    steps = [abs(b - a) for a, b in zip(first, first[1:], strict=False)]
    assert max(steps) <= kick + 1e-9, max(steps)
    assert probe.spin_until(lambda: near(w, 20.0), 10.0), 'the loop did not resume'
    assert 'voltage_command resumed' in plant.output()


def _bag_messages(bag: Path) -> list[tuple[str, int, object]]:
    from pmsm_bags.bag import BagReader, decode

    with BagReader(bag) as r:
        types = {t: i.type for t, i in r.topics.items()}
        return [(m.topic, m.log_ns, decode(types[m.topic], m.data)) for m in r.messages()]


def test_plant_sigkill_controller_stale_zero_recorder_goes_on(procs, probe, tmp_path):
    bag = tmp_path / 'bag'
    # 250 Hz instead of 1 kHz: what is tested does not depend on the rate, and four processes
    # at 1 kHz on two cores (with the rest of the suite) can starve the controller's watchdog
    # timer for longer than the bound below.
    rec = start(procs, 'recorder', f'output:={bag}', 'flush_interval:=0.2')
    plant = start(procs, 'sim_plant', 'clock:=wall', 'rate_hz:=250.0')
    ctl = start(procs, 'fstpid_controller', 'mode:=pid', 'state_decimation:=10',
                'rate_hz:=250.0')
    w = probe.watch
    _running(probe)
    assert rec.wait_for('recording to', 5.0)
    t_kill, t_kill_s = time.monotonic(), time.time()
    t_kill_wall = time.time_ns()
    plant.signal(signal.SIGKILL)

    def stale():
        return next(((t, s) for t, s in w.states if t > t_kill and s.get('stale') == 1.0), None)

    assert probe.spin_until(lambda: stale() is not None, 3.0), ctl.output()[-1000:]
    t_stale, s = stale()
    assert s['u'] == 0.0
    t_log = logged_after(ctl, 'no valid speed sample', t_kill_s)
    assert t_log is not None and t_log - t_kill_s <= STALE_TIMEOUT + 0.02 + 4e-3 + SLACK, \
        (t_log, t_kill_s)                       # + one 250 Hz period since the last sample
    probe.spin_for(0.2)
    after = [v for t, v in w.commands if t > t_kill]
    assert after and after[-1] == 0.0, after[-5:]
    # the rest of the graph keeps going: new references reach the recorder
    for k in range(5):
        probe.pub_ref.publish(_f(30.0 + k))
        probe.spin_for(0.05)
    probe.spin_for(0.5)
    assert rec.popen.poll() is None and ctl.popen.poll() is None
    rec.signal(signal.SIGINT)
    assert rec.popen.wait(20) == 0, rec.output()
    msgs = _bag_messages(bag)
    refs = [m.data for t, _, m in msgs if t == '/pmsm/speed_reference']
    assert refs[-5:] == [30.0, 31.0, 32.0, 33.0, 34.0], refs[-6:]
    late = [(ns, m) for t, ns, m in msgs if t == '/pmsm/fstpid_controller/state'
            and ns > t_kill_wall]
    labels = late[0][1].layout.dim[0].label.split(',')
    assert any(m.data[labels.index('stale')] == 1.0 for _, m in late)
    cmds = [m.data for t, ns, m in msgs if t == '/pmsm/voltage_command' and ns > t_kill_wall]
    assert cmds and cmds[-1] == 0.0


def test_recorder_sigkill_then_bag_recover(procs, probe, tmp_path):
    bag = tmp_path / 'killed'
    rec = start(procs, 'recorder', f'output:={bag}', 'flush_interval:=0.5')
    start(procs, 'sim_plant', 'clock:=wall')
    start(procs, 'fstpid_controller', 'mode:=pid')
    _running(probe, settle=2.5)
    assert rec.wait_for('recording to', 5.0)
    t_kill = time.time_ns()
    rec.signal(signal.SIGKILL)
    rec.popen.wait(10)
    p = pmsm_cli('metrics', str(bag))
    assert p.returncode == 2 and 'bag-recover' in p.stderr, p.stderr
    p = pmsm_cli('bag-recover', str(bag))
    assert p.returncode == 0, p.stderr
    msgs = _bag_messages(bag)         # every message decodes
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
              for x, _, m in msgs if x == '/pmsm/speed']
    assert len(stamps) > 1000 and sum(1 for x, _, _ in msgs if x == '/pmsm/voltage_command') \
        > 1000
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    assert max(gaps) < 0.2, max(gaps)       # no chunk missing in the middle
    last = max(ns for _, ns, _ in msgs)
    assert (t_kill - last) * 1e-9 < 0.5 + 1.0, (t_kill - last) * 1e-9   # one chunk + load
    p = pmsm_cli('metrics', str(bag), '--json')
    assert p.returncode == 0, p.stderr


def test_daq_fake_backend_error_midrun_zero_volts_and_reconnect(procs, probe):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    status: list[tuple[float, str]] = []
    applied: list[tuple[float, float]] = []
    probe.node.create_subscription(
        DiagnosticStatus, '/pmsm/daq_bridge/status',
        lambda m: status.append((time.monotonic(), m.message)),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    probe.node.create_subscription(Float64, '/pmsm/daq_bridge/applied_voltage',
                                   lambda m: applied.append((time.monotonic(), m.data)), QOS)
    # 2 device operations per period at 100 Hz: the error comes about 6 s into the run
    bridge = start(procs, 'daq_bridge', 'backend:=fake', 'rate_hz:=100.0',
                   'fake.fail_after:=1200', 'fake.fail_for:=3', 'reconnect_period:=0.3')
    start(procs, 'fstpid_controller', 'mode:=pid', 'rate_hz:=100.0')
    w = probe.watch
    assert probe.spin_until(lambda: len(w.commands) > 20 and len(applied) > 20, 40.0), \
        bridge.output()[-1000:]
    # the probe must be matched before the error, or it cannot see the outage
    assert not any(s.startswith('error') for _, s in status), 'error before the probe matched'
    set_reference(probe, 20.0)

    def err():
        return next(((t, s) for t, s in status if s.startswith('error')), None)

    assert probe.spin_until(lambda: err() is not None, 10.0), (status, bridge.output()[-800:])
    t_err, text = err()
    assert 'fake device error' in text
    assert probe.spin_until(lambda: any(s == 'connected' and t > t_err for t, s in status),
                            5.0), status
    t_back = next(t for t, s in status if s == 'connected' and t > t_err)
    # two failed reopens 0.3 s apart: from the bridge's own log stamps (the probe's receive
    # times of the latched status bunch up on a loaded machine)
    t_err_log = logged_after(bridge, 'device error', 0.0)
    t_back_log = logged_after(bridge, 'device reconnected', 0.0)
    assert t_err_log and t_back_log and 0.5 <= t_back_log - t_err_log <= 3.0, \
        (t_err_log, t_back_log)
    # while disconnected nothing is written: the longest silence in ~/applied_voltage is the
    # outage, and the last value before it is the 0 V written at the error
    assert probe.spin_until(lambda: applied and applied[-1][0] > t_back, 5.0)
    gaps = [(b[0] - a[0], i) for i, (a, b) in enumerate(zip(applied, applied[1:],
                                                              strict=False))]
    gap, i = max(gaps)
    assert gap >= 0.5, gap
    assert applied[i][1] == 0.0, applied[i - 3:i + 2]
    n = len(w.speeds)
    assert probe.spin_until(lambda: len(w.speeds) > n + 50, 5.0), 'no samples after reconnect'
    assert all(U_MIN <= v <= U_MAX for _, v in applied)
    out = bridge.output()
    assert 'device error' in out and 'device reconnected' in out and 'Traceback' not in out


def _gains(probe) -> dict:
    return probe.params('fstpid_controller').get(['kp', 'ki', 'kd'])


def test_identification_killed_halfway_keeps_gains_plant_to_zero(procs, probe, tmp_path):
    from std_srvs.srv import Trigger

    plant = start(procs, 'sim_plant', 'clock:=wall')
    start(procs, 'fstpid_controller', 'mode:=pid', 'kp:=0.06', 'ki:=1.2')
    ident = start(procs, 'identification', f'model_path:={tmp_path / "model.yaml"}',
                  'figures:=false', 'settle_time:=0.5', 'chirp.duration:=8.0')
    w = probe.watch
    _running(probe)
    before = _gains(probe)
    assert before == {'kp': 0.06, 'ki': 1.2, 'kd': 0.0}
    cli = probe.node.create_client(Trigger, '/pmsm/identification/identify')
    assert probe.spin_until(cli.service_is_ready, 20.0)
    cli.call_async(Trigger.Request())
    params = probe.params('fstpid_controller')
    assert probe.spin_until(lambda: params.get(['mode'])['mode'] == 'off', 10.0), \
        ('the controller was not switched off', ident.output()[-1500:])
    probe.spin_for(1.5)                         # into the chirp
    n = len(w.commands)
    # a window of 1 s (not 0.2 s): this probe takes ~3000 messages/s in Python and, on a
    # loaded machine, falls behind by more than 0.2 s (seen once in a clean-clone run)
    probe.spin_for(1.0)
    assert len(w.commands) > n + 50 and any(v != 0.0 for _, v in w.commands[n:]), \
        ('identification is not driving the plant', ident.output()[-1500:])
    t_kill, t_kill_wall = time.monotonic(), time.time()
    ident.signal(signal.SIGKILL)
    delay = watchdog_delay(probe, plant, t_kill, t_kill_wall)
    assert delay <= COMMAND_TIMEOUT + SLACK, delay
    t_zero, _ = _first_zero_after(w.applied, t_kill)
    probe.spin_for(0.5)
    assert all(v == 0.0 for t, v in w.applied if t > t_zero)
    assert _gains(probe) == before
    assert not (tmp_path / 'model.yaml').exists()


def test_tune_killed_halfway_keeps_gains(procs, probe):
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    plant = start(procs, 'sim_plant', 'clock:=wall')
    ctl = start(procs, 'fstpid_controller', 'mode:=pid', 'kp:=0.06', 'ki:=1.2')
    tuner = start(procs, 'acs_tuner', f'model.num:={TABLE1_RAD}', f'model.den:={TABLE1_DEN}',
                  'acs.iterations:=1000', 'acs.patience:=0')
    progress: list[str] = []
    probe.node.create_subscription(String, '/pmsm/acs_tuner/progress',
                                   lambda m: progress.append(m.data), 10)
    w = probe.watch
    _running(probe)
    before = _gains(probe)
    cli = probe.node.create_client(Trigger, '/pmsm/acs_tuner/tune')
    assert probe.spin_until(cli.service_is_ready, 20.0), tuner.output()[-800:]
    fut = cli.call_async(Trigger.Request())
    assert probe.spin_until(lambda: len(progress) >= 1, 90.0), tuner.output()[-800:]
    assert not fut.done(), fut.result()
    tuner.signal(signal.SIGKILL)
    tuner.popen.wait(10)
    n = len(w.commands)
    probe.spin_for(0.5)
    assert _gains(probe) == before
    assert len(w.commands) > n + 200 and not w.commands_outside(start=n)
    t_stop_wall = time.time()
    ctl.stop()                                  # end of the session: the plant goes to 0 V
    t_gone = time.monotonic()
    assert probe.spin_until(lambda: _first_zero_after(w.applied, t_gone) is not None, 3.0)
    assert logged_after(plant, 'no valid voltage_command', t_stop_wall) is not None
    probe.spin_for(0.3)
    assert w.applied[-1][1] == 0.0
