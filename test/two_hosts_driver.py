"""Two hosts on one machine: the plant on host A, the controller on host B, joined by a veth.

Run by ``test/test_two_hosts.py`` as ``unshare -m python test/two_hosts_driver.py OUT.json``
inside the test's own private network namespace (scripts/isolated). It

1. mounts a tmpfs on /run (private mount namespace: the machine's /run is not touched) and
   makes two network namespaces ``pmsm_a`` and ``pmsm_b`` joined by a veth pair
   ``10.77.0.1/24`` <-> ``10.77.0.2/24`` (they exist only inside the test's namespace);
2. runs, in each "host", the nodes with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and
   ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (as two machines would: no shared memory between
   them), plus a probe process that records what that host sees (JSON lines);
3. scenario ``single``: plant and controller both on host A: a closed-loop speed step with
   the lockstep plant (the project's protocol for the paper's tests: deterministic);
   scenario ``two``: plant on A, controller on B: the same step; then the plant restarted
   with the wall clock, and the veth brought down for ``CUT_S`` seconds and up again;
4. writes the probes' records and the node logs to OUT.json and removes the namespaces.

``python test/two_hosts_driver.py probe ROLE FILE`` is the probe itself (run inside a host).
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
CONFIG = ROOT / 'src' / 'pmsm_bringup' / 'config'
HOSTS = {'pmsm_a': ('veth_a', '10.77.0.1/24'), 'pmsm_b': ('veth_b', '10.77.0.2/24')}
REF = 20.0                 # rad/s, the step
RATE = 200.0               # Hz: the loop rate here (low CPU on a shared 2-core machine)
STEP_N = 2000              # samples of the lockstep step response recorded
CUT_S = 2.0                # s with the link down
RECOVER_TIMEOUT = 15.0     # s
AFTER_S = 4.0              # s recorded after the link is back


# ----------------------------------------------------------------------------- probe

def probe(role: str, path: str) -> None:
    """Record what one side sees: ``plant`` the applied voltage, ``controller`` the
    controller's ~/state rows (and it publishes the reference step)."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64, Float64MultiArray

    stop = []
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = rclpy.create_node(f'probe_{role}', namespace='/pmsm')
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    out = open(path, 'w', buffering=1)  # noqa: SIM115 - closed at exit
    now = time.monotonic
    rows: dict[str, list] = {'applied': [], 'state': []}

    def put(kind: str, *vals) -> None:
        rows[kind].append(1)
        out.write(json.dumps([kind, now(), *vals]) + '\n')

    if role == 'plant':
        node.create_subscription(Float64, 'sim_plant/applied_voltage',
                                 lambda m: put('applied', m.data), qos)
    labels: list[str] = []
    shown = []

    def on_state(m: Float64MultiArray) -> None:
        if not labels:
            labels.extend(m.layout.dim[0].label.split(','))
        d = dict(zip(labels, m.data, strict=False))
        if d['reference'] == REF:
            shown.append(1)
        put('state', d['t'], d['reference'], d['speed'], d['u'], d['stale'], time.time())

    if role == 'controller':
        node.create_subscription(Float64MultiArray, 'fstpid_controller/state', on_state, qos)
    pub = node.create_publisher(Float64, 'speed_reference', qos)
    ex = EventsExecutor()
    ex.add_node(node)
    stepped = False
    t_ready = None
    out.write(json.dumps(['probe', now(), role]) + '\n')
    try:
        while rclpy.ok() and not stop:
            ex.spin_once(timeout_sec=0.05)
            if role != 'controller':
                continue
            if stepped:
                if now() - t_ready > 0.5:     # keep it known to a restarted controller
                    t_ready = now()
                    pub.publish(Float64(data=REF))
                continue
            if t_ready is None and len(rows['state']) > RATE:
                t_ready = now()
            if t_ready is not None and now() - t_ready > 0.5:
                if shown:
                    stepped = True
                    out.write(json.dumps(['step', now()]) + '\n')
                else:
                    pub.publish(Float64(data=REF))      # until the controller shows it
    except KeyboardInterrupt:
        pass
    finally:
        out.close()
        node.destroy_node()
        rclpy.try_shutdown()


# ----------------------------------------------------------------------------- driver

def sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def _pdeathsig() -> None:
    ctypes.CDLL(None).prctl(1, signal.SIGTERM)      # PR_SET_PDEATHSIG: die with the driver
    os.setsid()


def make_hosts() -> None:
    sh('mount', '-t', 'tmpfs', 'pmsm_run', '/run')   # private mount namespace only
    os.makedirs('/run/netns', exist_ok=True)
    for ns in HOSTS:
        sh('ip', 'netns', 'add', ns)
        sh('ip', '-n', ns, 'link', 'set', 'lo', 'up')
    sh('ip', 'link', 'add', 'veth_a', 'type', 'veth', 'peer', 'name', 'veth_b')
    for ns, (dev, addr) in HOSTS.items():
        sh('ip', 'link', 'set', dev, 'netns', ns)
        sh('ip', '-n', ns, 'addr', 'add', addr, 'dev', dev)
        sh('ip', '-n', ns, 'link', 'set', dev, 'up', 'multicast', 'on')
        sh('ip', '-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev)   # DDS discovery


def remove_hosts() -> None:
    for ns in HOSTS:
        subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)


class Host:
    """Processes started inside one network namespace."""

    prefix = ''                # of the log and probe files (several hosts in one folder)

    def __init__(self, ns: str, work: Path) -> None:
        self.ns = ns
        self.work = work
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []
        self.env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}   # the graph's environment

    def start(self, tag: str, argv: list[str]) -> subprocess.Popen:
        log = self.work / f'{self.prefix}{tag}.log'
        env = dict(os.environ, FASTDDS_BUILTIN_TRANSPORTS='UDPv4', PYTHONUNBUFFERED='1',
                   **self.env)
        env.pop('ROS_STATIC_PEERS', None)
        fh = open(log, 'wb')  # noqa: SIM115 - the child keeps its copy
        p = subprocess.Popen(['ip', 'netns', 'exec', self.ns, *argv], stdout=fh,
                             stderr=subprocess.STDOUT, env=env, preexec_fn=_pdeathsig)
        fh.close()
        self.procs.append((tag, p, log))
        return p

    def node(self, exe: str, *params: str) -> subprocess.Popen:
        args = [str(VENV_BIN / exe), '--ros-args', '-r', '__ns:=/pmsm']
        if (CONFIG / f'{exe}.yaml').exists():
            args += ['--params-file', str(CONFIG / f'{exe}.yaml')]
        for p in params:
            args += ['-p', p]
        return self.start(exe, args)

    def probe(self, role: str) -> Path:
        path = self.work / f'{self.prefix}probe_{role}.jsonl'
        self.start(f'probe_{role}', [sys.executable, __file__, 'probe', role, str(path)])
        return path


def stop_all(hosts: list[Host]) -> dict[str, str]:
    everything = [(t, p, log) for h in hosts for t, p, log in h.procs]
    for _t, p, _log in everything:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for _t, p, _log in everything:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)
    return {t: log.read_text(errors='replace')[-4000:] for t, _p, log in everything}


def read_rows(path: Path) -> list:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:     # a line cut by the stop
            pass
    return rows


def wait_rows(path: Path, pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred(read_rows(path)):
            return True
        time.sleep(0.2)     # polling a file another process writes: no event to wait on
    return False


def scenario(name: str, work: Path) -> dict:
    """``single``: both nodes on host A; ``two``: plant on A, controller on B.

    Phase 1 (both): the lockstep plant and a closed-loop step, ``STEP_N`` samples recorded.
    Phase 2 (``two`` only): the plant restarted with the wall clock at ``RATE``; once the
    loop runs again, the veth is brought down for ``CUT_S`` seconds and up again.
    """
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    a = Host('pmsm_a', work)
    b = Host('pmsm_b', work) if name == 'two' else a
    events: dict = {}
    try:
        plant = a.node('sim_plant', 'clock:=lockstep')
        # as `pmsm launch` in lockstep: the wall-time stale watchdog must not fire on a
        # loaded machine while the plant waits for answers
        ctl = b.node('fstpid_controller', 'mode:=pid', 'state_decimation:=1',
                     'stale_timeout:=60.0', 'lockstep:=true')
        pa, pb = a.probe('plant'), b.probe('controller')

        def alive() -> None:
            dead = [t for h in {a, b} for t, p, _ in h.procs if p.poll() is not None
                    and p not in (plant, ctl)]
            if dead:
                raise RuntimeError(f'process(es) {dead} exited')

        def stepped(rows) -> bool:
            alive()
            return any(r[0] == 'step' for r in rows)

        events['discovered'] = wait_rows(pb, stepped, 90.0)
        if not events['discovered']:
            raise RuntimeError('no step: the controller never got samples and a reference')
        events['t_step'] = next(r[1] for r in read_rows(pb) if r[0] == 'step')

        def recorded(rows) -> bool:
            alive()
            return sum(1 for r in rows if r[0] == 'state' and r[3] == REF) > STEP_N + 50

        events['step_recorded'] = wait_rows(pb, recorded, 120.0)
        for p in (plant, ctl):
            os.killpg(p.pid, signal.SIGINT)
            p.wait(15)
        events['lockstep_plant_log'] = (work / 'sim_plant.log').read_text(errors='replace')
        if name == 'two':
            events['t_wall_start'] = time.monotonic()
            a.procs = [x for x in a.procs if x[1] is not plant]
            b.procs = [x for x in b.procs if x[1] is not ctl]
            plant = a.node('sim_plant', 'clock:=wall', f'rate_hz:={RATE}')
            # gains that hold at 200 Hz with up to 10 ms of delay (>= 10.5 dB / 78 deg on Table
            # 1): the configured 1 kHz gains have 1.1 dB / 4.5 deg at 200 Hz with no delay at
            # all, so the recovered loop's settling hung on the link's latency under load
            ctl = b.node('fstpid_controller', 'mode:=pid', 'kp:=0.005', 'ki:=0.6', 'kd:=0.0',
                         'state_decimation:=1', f'rate_hz:={RATE}')

            def running(rows) -> bool:
                alive()
                return sum(1 for r in rows if r[0] == 'applied' and r[2] > 0.0
                           and r[1] > events['t_wall_start']) > 2 * RATE

            events['wall_running'] = wait_rows(pa, running, 60.0)
            events['wall_offset'] = time.time() - time.monotonic()
            events['t_down'] = time.monotonic()
            sh('ip', '-n', 'pmsm_a', 'link', 'set', 'veth_a', 'down')
            time.sleep(CUT_S)                  # the cut itself is the experiment's duration
            events['t_up'] = time.monotonic()
            sh('ip', '-n', 'pmsm_a', 'link', 'set', 'veth_a', 'up')

            def recovered(rows) -> bool:
                return any(r[0] == 'applied' and r[1] > events['t_up'] + 0.5 and r[2] > 0.0
                           for r in rows)

            events['recovered'] = wait_rows(pa, recovered, RECOVER_TIMEOUT)
            time.sleep(AFTER_S)                # the recovered loop on record
    finally:
        logs = stop_all([a] if b is a else [a, b])
    return {'events': events, 'plant_side': read_rows(pa), 'controller_side': read_rows(pb),
            'logs': logs}


def main(out: str) -> int:
    work = Path(out).parent / 'two_hosts_work'
    result: dict = {}
    try:
        make_hosts()
        result['single'] = scenario('single', work / 'single')
        result['two'] = scenario('two', work / 'two')
    except Exception as e:  # noqa: BLE001 - reported to the test, which fails on it
        result['error'] = f'{type(e).__name__}: {e}'
    finally:
        remove_hosts()
    Path(out).write_text(json.dumps(result))
    return 0


if __name__ == '__main__':
    if len(sys.argv) >= 2 and sys.argv[1] == 'probe':
        probe(sys.argv[2], sys.argv[3])
    else:
        sys.exit(main(sys.argv[1]))
