"""Live view benchmark: the view's CPU at 1 kHz and the loop's latency with and without it.

Processes (inside the bench namespace, each its own process, as ``pmsm launch`` starts them):
``sim_plant`` (clock wall, the drive profile's rate, config/sim_plant.yaml) and
``fstpid_controller`` (config/fstpid_controller.yaml, mode pid), running through the whole
group; this process publishes a square speed reference (40 <-> 80 rad/s every 2 s) and reads
the controller's ``~/state`` and the plant's ``~/status`` with their publish times (about 100
messages/s: the probe itself loads the machine little).

The run alternates three arms of ``PMSM_BENCH_VIEW_S`` seconds each (default 10),
``PMSM_BENCH_VIEW_ROUNDS`` times (default 10; each round in another order), side by side in one
run on the same loop (about 12 min in all with the defaults, both settings; with 4 rounds the
two arms without a client differed by up to 2 points on this host, more than the goal):

* ``without``: no view;
* ``with``: the ``view`` process (config/view.yaml, port 0, at the niceness graph.yaml gives
  it) and a Foxglove-protocol client in a process of its own, at normal priority, subscribed
  to every channel the view advertises (every graph topic, ``~/gains``, ``~/acs_progress``)
  that only counts the frames and reads the speed stamps: the view sends each channel at
  most ``max_rate_hz`` messages a second (config/view.yaml), the 1 kHz ones decimated;
* ``idle``: the view running with no client (it then subscribes to nothing).

Figures:

* ``view_cpu_percent``: CPU time (user + system, /proc/<pid>/stat) of the view process over
  the ``with`` arms / their wall time, % of one core; ``view_cpu_percent_idle`` the same for
  the ``idle`` arms;
* ``view_loop_latency_p50_us_<arm>_view`` (and ``_p99_``), ``<arm>`` = ``with``,
  ``without``, ``idle``: from a sample's stamp (the plant's system time at its deadline) to the
  controller's answer going out, measured on every 10th sample: the publish time (the
  middleware's source timestamp) of the ``~/state`` the controller publishes right after
  the command (an upper bound by the few microseconds that takes), minus the stamp ``t`` it
  carries; pooled over the arm's runs; ``view_loop_within_period_percent_<arm>_view``:
  the share of those samples answered within one period (1 ms at 1 kHz);
  ``view_loop_within_period_cost_points``: ``without`` minus ``with`` of that share, what a
  client costs the loop (goal <= 1 point; its note gives ``without`` minus ``idle``, the noise
  of the run: an idle view takes no message);
* ``view_plant_periods_on_time_percent_<arm>_view``: the plant's periods on time (its own
  deadline accounting, every period, from its ``~/status`` counters) in each arm;
* ``view_delivered_percent``: speed samples the client received over those the view is to
  send in the same span (``max_rate_hz`` a second while the plant publishes faster; the
  plant's ``~/status`` counters give the span and what it published): what the view lost on
  top of the decimation.

Then the same again with the loop real-time (every thread of the plant's and the controller's
process at SCHED_FIFO 70, as the README recommends on the rig): each figure suffixed ``_fifo``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from benchkit import (
    CONFIG,
    cpu_seconds,
    fig,
    load_note,
    main,
    node_command,
    start,
    stop,
    wait_for_line,
)
from pmsm_common.drive import DRIVE

NS = '/pmsm'
ARMS = ('without', 'with', 'idle')
SETTLE_S = 3.0
"""Seconds between an arm's starts (the view's and the client's imports, the discovery of
their readers) and its measurement, in every arm alike."""
# the view's niceness as `pmsm launch --view` gives it (graph.yaml, graph.view.nice)
# the channels the view advertises from the start: its topics (config/view.yaml) and the two
# derived ones (~/gains, ~/acs_progress)
VIEW_CHANNELS = len(yaml.safe_load((CONFIG / 'view.yaml').read_text())['/**/view']
                    ['ros__parameters']['topics']) + 2
VIEW_NICE = int(yaml.safe_load((CONFIG / 'graph.yaml').read_text())['graph']['view']
                .get('nice') or 0)
# the most messages a second the view sends per channel (config/view.yaml, else its default)
VIEW_RATE = float(yaml.safe_load((CONFIG / 'view.yaml').read_text())['/**/view']
                  ['ros__parameters'].get('max_rate_hz', 200.0))

CLIENT = r'''
import json, signal, struct, sys, threading
from websockets.sync.client import connect
url, out, want = sys.argv[1], sys.argv[2], int(sys.argv[3])
stop = threading.Event()
signal.signal(signal.SIGINT, lambda *a: stop.set())
signal.signal(signal.SIGTERM, lambda *a: stop.set())
head = struct.Struct('<BIQ')
counts, stamps, channels = {}, [], {}
with connect(url, subprotocols=['foxglove.sdk.v1'], max_size=None) as ws:
    while '/pmsm/speed' not in channels.values() or len(channels) < want:
        m = json.loads(ws.recv(timeout=20))
        if m['op'] == 'advertise':
            channels.update({c['id']: c['topic'] for c in m['channels']})
    subs = [{'id': cid, 'channelId': cid} for cid in channels]
    ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
    speed = next(c for c, t in channels.items() if t == '/pmsm/speed')
    print(f'subscribed {len(subs)} channels', flush=True)
    while not stop.is_set():
        try:
            f = ws.recv(timeout=0.2)
        except TimeoutError:
            continue
        if isinstance(f, str):
            continue
        op, sid, _ = head.unpack_from(f)
        counts[sid] = counts.get(sid, 0) + 1
        if sid == speed:
            sec, ns = struct.unpack_from('<iI', f, head.size + 4)
            stamps.append(sec * 1_000_000_000 + ns)
with open(out, 'w') as fh:
    json.dump({'counts': {channels[k]: v for k, v in counts.items()}, 'speed_stamps': stamps},
              fh)
'''


def _ros(node: str, *extra: str) -> list[str]:
    return node_command(node, NS, *extra, node=node)


class _Probe:
    """This process's rclpy side: the reference; the controller's ``~/state`` (every 10th
    sample: its stamp ``t`` and, from the middleware, the state's publish time, right after
    the command's) and the plant's ``~/status`` (its counters), both with message info on a
    SingleThreadedExecutor (this rclpy's EventsExecutor gives no info). About 100 messages/s:
    the probe adds little load, and its own wake-ups do not count in the latency."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64, Float64MultiArray

        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node('view_bench_probe', namespace=NS)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.lat: list[tuple[int, float]] = []        # (stamp [ns], stamp -> state out [us])
        self.status: list[tuple[int, dict]] = []      # (publish time [ns], values)
        self.node.create_subscription(Float64MultiArray, 'fstpid_controller/state',
                                      self._on_state, qos)
        self.node.create_subscription(DiagnosticStatus, 'sim_plant/status', self._on_status,
                                      qos)
        self.ref = self.node.create_publisher(Float64, 'speed_reference', 10)
        self.Float64 = Float64
        self._level = None

    def _on_state(self, msg, info: dict) -> None:
        names = msg.layout.dim[0].label.split(',') if msg.layout.dim else []
        if 't' not in names:
            return
        t = msg.data[names.index('t')]
        if math.isfinite(t) and t > 0:
            stamp = round(t * 1e9)
            self.lat.append((stamp, (int(info['source_timestamp']) - stamp) * 1e-3))

    def _on_status(self, msg, info: dict) -> None:
        self.status.append((int(info['source_timestamp']),
                            {kv.key: kv.value for kv in msg.values}))

    def spin_for(self, seconds: float, guard=None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            level = 80.0 if int(time.monotonic() // 2.0) % 2 else 40.0
            if level != self._level:
                self._level = level
                self.ref.publish(self.Float64(data=level))
            if guard is not None:
                guard()
            self.ex.spin_once(timeout_sec=0.05)

    def latencies(self, t0_ns: int, t1_ns: int) -> np.ndarray:
        """Stamp -> state out [us] of the samples stamped in [t0, t1)."""
        return np.asarray([x for s, x in self.lat if t0_ns <= s < t1_ns], float)

    def plant(self, t0_ns: int, t1_ns: int) -> dict | None:
        """The plant's counters between its first report after t0 and its last before t1:
        ``{'t0', 't1', 'samples', 'periods', 'on_time'}`` (differences)."""
        inside = [(t, v) for t, v in self.status if t0_ns <= t < t1_ns and 'periods' in v]
        if len(inside) < 2:
            return None
        (ta, a), (tb, b) = inside[0], inside[-1]
        return {'t0': ta, 't1': tb, **{k: int(b[k]) - int(a[k])
                                       for k in ('samples', 'periods', 'on_time')}}

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


RT = ('-p', 'rt.policy:=fifo', '-p', 'rt.priority:=70', '-p', 'rt.lock_memory:=true', '-p',
      'rt.threads:=process')
"""The loop's real-time settings of the ``_fifo`` figures (what the README recommends on the
rig): every thread of the plant's and the controller's process at SCHED_FIFO 70."""


def bench(arm_s: float, rounds: int, work: Path, rt: bool = False) -> dict:
    logs = {n: work / f'{n}.log' for n in ('sim_plant', 'fstpid_controller')}
    extra = RT if rt else ()
    loop = {'sim_plant': start(_ros('sim_plant', '-p', 'clock:=wall', *extra),
                               logs['sim_plant']),
            'fstpid_controller': start(_ros('fstpid_controller', '-p', 'mode:=pid', *extra),
                                       logs['fstpid_controller'])}
    probe = _Probe()
    res = {a: {'lat': [], 'cpu': 0.0, 'wall': 0.0, 'periods': 0, 'on_time': 0}
           for a in ARMS}
    delivered, client_cpu = [], []

    def guard() -> None:
        for n, p in loop.items():
            if p.poll() is not None:
                raise RuntimeError(f'{n} died: {logs[n].read_text(errors="replace")[-800:]}')

    try:
        deadline = time.monotonic() + 60.0     # start, discovery, the first reference
        while not (len(probe.lat) > 10 and len(probe.status) > 1) \
                and time.monotonic() < deadline:
            probe.spin_for(0.2, guard)
        if not (probe.lat and probe.status):
            raise RuntimeError(f'the loop does not run: {len(probe.lat)} states, '
                               f'{len(probe.status)} plant reports')
        probe.spin_for(2.0, guard)              # a settled loop
        for k in range(rounds):
            # each round in another order: no arm always follows the same one
            for arm in ARMS[k % len(ARMS):] + ARMS[:k % len(ARMS)]:
                view = client = None
                tag = f'{arm}{k}'
                if arm != 'without':
                    vlog = work / f'view_{tag}.log'
                    view = start(_ros('view', '-p', 'port:=0'), vlog, VIEW_NICE)
                    port = wait_for_line(vlog, r'serving ws://127\.0\.0\.1:(\d+)', view, 60,
                                         lambda: probe.spin_for(0.1)).group(1)
                if arm == 'with':
                    clog, cout = work / f'client_{tag}.log', work / f'client_{tag}.json'
                    client = start([sys.executable, '-c', CLIENT, f'ws://127.0.0.1:{port}',
                                    str(cout), str(VIEW_CHANNELS)], clog)
                    wait_for_line(clog, r'subscribed \d+ channels', client, 60,
                                  lambda: probe.spin_for(0.1))
                probe.spin_for(SETTLE_S, guard)  # the starts (imports, discovery) over
                c0 = cpu_seconds(view.pid) if view else 0.0
                cc0 = cpu_seconds(client.pid) if client else 0.0
                t0, w0 = time.time_ns(), time.monotonic()
                probe.spin_for(arm_s, guard)
                t1, w1 = time.time_ns(), time.monotonic()
                r = res[arm]
                if view:
                    r['cpu'] += cpu_seconds(view.pid) - c0
                r['wall'] += w1 - w0
                if client:
                    client_cpu.append(100.0 * (cpu_seconds(client.pid) - cc0) / (w1 - w0))
                probe.spin_for(1.2, guard)      # the last reports of the arm
                lat = probe.latencies(t0, t1)
                r['lat'].append(lat)
                pl = probe.plant(t0, t1)
                if pl:
                    r['periods'] += pl['periods']
                    r['on_time'] += pl['on_time']
                if client:
                    stop(client)
                    got = json.loads(cout.read_text())
                    cs = np.asarray(got['speed_stamps'], np.int64)
                    if pl:
                        inside = int(((cs >= pl['t0']) & (cs < pl['t1'])).sum())
                        span = (pl['t1'] - pl['t0']) * 1e-9
                        delivered.append((inside, min(pl['samples'], round(VIEW_RATE * span)),
                                          pl['samples']))
                if view and stop(view) != 0:
                    raise RuntimeError(f'view exit code {view.returncode}: '
                                       f'{(work / f"view_{tag}.log").read_text()[-800:]}')
                print(f'  {tag}: {lat.size} latencies, p50 '
                      f'{np.median(lat) if lat.size else math.nan:.0f} us, view cpu '
                      f'{100.0 * (r["cpu"] / r["wall"]) if view else 0.0:.1f} %',
                      file=sys.stderr, flush=True)
    finally:
        probe.close()
        for p in loop.values():
            stop(p)
    return {'res': res, 'delivered': delivered, 'client_cpu': client_cpu}


def run() -> dict:
    figs = {}
    for rt in (False, True):
        figs.update(_figures(rt))
    return figs


def _figures(rt: bool) -> dict:
    """The group's figures with the loop at the default settings, or (``rt``, suffixed
    ``_fifo``) at SCHED_FIFO (:data:`RT`)."""
    arm_s = float(os.environ.get('PMSM_BENCH_VIEW_S', '10'))
    rounds = int(os.environ.get('PMSM_BENCH_VIEW_ROUNDS', '10'))
    with tempfile.TemporaryDirectory(prefix='bench_view_') as tmp:
        out = bench(arm_s, rounds, Path(tmp), rt)
    res = out['res']
    period_us = DRIVE.ts * 1e6
    where = (f'{rounds} x {arm_s:g} s per arm, arms alternated on one running loop '
             f'(sim_plant on the wall clock at {DRIVE.rate_hz:g} Hz, profile {DRIVE.name}, '
             f'+ fstpid_controller pid; '
             f'{"every thread of both at SCHED_FIFO 70" if rt else "default settings"}); '
             f'{load_note()} after')
    lat = {a: np.concatenate(r['lat']) if r['lat'] else np.array([]) for a, r in res.items()}

    def pct(a: str, q: float) -> float:
        x = lat[a]
        return round(float(np.percentile(x, q)), 1) if x.size else math.nan

    def within(a: str) -> float:
        x = lat[a]
        return round(100.0 * float(np.mean(x < period_us)), 3) if x.size else math.nan

    def on_time(a: str) -> float:
        r = res[a]
        return round(100.0 * r['on_time'] / r['periods'], 3) if r['periods'] else math.nan

    def cpu(a: str) -> float:
        r = res[a]
        return round(100.0 * r['cpu'] / r['wall'], 1) if r['wall'] else math.nan

    got = sum(g for g, _, _ in out['delivered'])
    due = sum(n for _, n, _ in out['delivered'])
    published = sum(n for _, _, n in out['delivered'])
    ccpu = float(np.mean(out['client_cpu'])) if out['client_cpu'] else math.nan
    figs = {
        'view_cpu_percent': fig(
            cpu('with'), '% of one core',
            f'view process (nice {VIEW_NICE}), a Foxglove client subscribed to every channel, '
            f'at most {VIEW_RATE:g} messages/s each (the client process itself {ccpu:.1f} %); '
            f'{where}'),
        'view_cpu_percent_idle': fig(
            cpu('idle'), '% of one core',
            f'view process, no client (no topic subscribed); {where}'),
        'view_delivered_percent': fig(
            round(100.0 * got / due, 3) if due else math.nan, '%',
            f'speed samples the client received ({got}) over those the view is to send in the '
            f'same span ({due}: {VIEW_RATE:g} a second; the plant published {published}, its '
            f'~/status counters); {where}'),
        'view_loop_within_period_cost_points': fig(
            round(within('without') - within('with'), 3), 'points',
            f"the loop's answers within one period without the view minus with the view "
            f'serving a client (goal <= 1); without minus idle '
            f"{within('without') - within('idle'):+.2f} points (the run's noise: an idle view "
            f'takes no message); {where}'),
    }
    what = {'with': f'view serving every channel to a client (at most {VIEW_RATE:g}/s each)',
            'without': 'no view', 'idle': 'view running, no client'}
    for arm in ARMS:
        side = f'{arm}_view'
        figs[f'view_loop_latency_p50_us_{side}'] = fig(
            pct(arm, 50), 'us',
            f"sample stamp -> the controller's answer out (its ~/state, published after the "
            f'command; every 10th sample, {lat[arm].size} samples); {what[arm]}; {where}')
        figs[f'view_loop_latency_p99_us_{side}'] = fig(pct(arm, 99), 'us',
                                                       f'same, p99; {what[arm]}')
        figs[f'view_loop_within_period_percent_{side}'] = fig(
            within(arm), '%', f'same samples, answered within one period '
                              f'({period_us:g} us); {what[arm]}')
        figs[f'view_plant_periods_on_time_percent_{side}'] = fig(
            on_time(arm), '%', f"the plant's periods on time (its own deadline accounting, "
                               f'{res[arm]["periods"]} periods); {what[arm]}')
    if rt:
        figs = {f'{k}_fifo': {**v, 'note': v['note'] + '; the loop at SCHED_FIFO 70'}
                for k, v in figs.items()}
    return figs


if __name__ == '__main__':
    main(run)
