"""Soak benchmark: the loop graph in wall-clock mode at 1 kHz with the recorder on, the
separate loop and the composed loop one after the other in the same run.

Loops (``PMSM_SOAK_LOOPS``, comma-separated, default ``separate,composed,composed_fifo``):

* ``separate``: ``sim_plant`` (clock wall, 1 kHz, EventsExecutor, config/sim_plant.yaml) and
  ``fstpid_controller`` (mode pid, its defaults), each its own process, as ``pmsm launch``
  starts them: every answer is a DDS round trip between two processes;
* ``composed``: ``pmsm_loop`` (the two nodes in one process, its loop thread driving the
  period, as ``pmsm launch --compose loop`` starts it), with the default real-time settings
  (``rt.policy: other``);
* ``composed_fifo``: the same with ``rt.policy: fifo``, ``rt.priority: 70`` and
  ``rt.lock_memory: true`` (applied only where the system allows them; the note says what the
  loop thread got), and the recorder's threads at ``rt.policy: fifo``, ``rt.priority: 60``
  (below the loop: its receive times are the figures' clock, so at SCHED_OTHER behind the
  loop's threads they would count its wait as the loop's).

Each with ``recorder`` (config/recorder.yaml, bag in a temporary directory); this process
publishes a square speed reference (40 <-> 80 rad/s every 2 s) and a load step every 5 s, and
samples CPU and RSS of the processes from /proc. Figures carry the loop as suffix
(``soak_periods_on_time_percent_separate``, ``soak_latency_us_p99_composed``, ...).

Duration: ``PMSM_SOAK_S`` seconds (default 600) of running loop, each loop.

Start and end are made exact with the plant's ``paused`` parameter: the plant starts paused,
is released once its own ``speed`` writer is matched with every reader (``speed_subscribers``
of its ``~/status``: this process's graph can list the recorder's reader up to about 0.4 s
before the plant's participant has matched it, and the samples of that time reached nobody),
the recorder's readers are matched with the loop's writers and the recorder has taken its
snapshot of the controller's parameters; it is paused again before the recorder stops. So
every sample the plant published during the run was published to a matched recorder.

Figures (from the bag; log times are the recorder's receive times, ``time.time_ns()``, and
the speed stamp is the plant's system time at the sample deadline, the same clock):

* ``soak_latency_us_p99`` / ``soak_latency_us_max``: per cycle ``k``,
  ``latency_k = log_time(voltage_command_k) - stamp(speed_k)``: from the plant's sample
  deadline to the answer's arrival in a third process (the controller answers each sample
  with exactly one command, so the k-th command answers the k-th sample). It covers plant
  publish -> controller -> recorder, an upper bound of what the plant sees up to the
  recorder's own wake-up.
* ``soak_cycles_within_1ms_percent``: share of cycles with ``latency_k < 1 ms``, i.e. the
  answer came before the next sample deadline (the plant applies a later answer one period
  late).
* ``soak_periods_on_time_percent``: periods answered on time over the NOMINAL count of
  periods of the run (the plant's deadline accounting, ``~/status`` in the bag: every 1 ms
  window from the release to the pause counts, also those in which no sample was emitted).
  A period is answered on time when a sample was emitted in its window and its command
  reached the recorder before the window closed (window = the plant's schedule, its origin
  from ``schedule_origin_unix_ns`` of ``~/status``). The note has the plant's own counts
  (late, overrun, skipped periods).
* ``soak_lost_messages``: (samples the plant published - speed messages in the bag) +
  (commands the plant received - commands in the bag); the plant's counts are from its
  shutdown line.
* ``soak_rss_growth_mb``: sum over the three processes of RSS(end) - RSS(after the first
  10 % of the run), in MiB.
* ``soak_cpu_percent_<process>``: CPU time (user + system) / run time, % of one core; the
  note holds the per-interval series (10 intervals) to show any drift.
"""

from __future__ import annotations

import math
import os
import re
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from benchkit import CONFIG, ROOT, VENV_BIN, cpu_rss, main, node_command, start, stop

NS = '/pmsm'


def _ros(node: str, *extra: str) -> list[str]:
    return node_command(node, NS, *extra, node=node)


def _read_bag(bag: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
    """(speed stamps [ns], speed log times [ns], command log times [ns], the plant's
    ~/status reports as {message, key: value}) from the bag."""
    from pmsm_bags.bag import BagReader, decode

    stamps, slog, clog, status = [], [], [], []
    st_topic = f'{NS}/sim_plant/status'
    with BagReader(bag) as r:
        for m in r.messages([f'{NS}/speed', f'{NS}/voltage_command', st_topic]):
            if m.topic.endswith('/speed'):
                sec, nsec = struct.unpack_from('<iI', m.data, 4)   # CDR: header.stamp first
                stamps.append(sec * 1_000_000_000 + nsec)
                slog.append(m.log_ns)
            elif m.topic == st_topic:
                d = decode(r.topics[m.topic].type, m.data)
                status.append({'message': d.message, **{kv.key: kv.value for kv in d.values}})
            else:
                clog.append(m.log_ns)
    return (np.asarray(stamps, np.int64), np.asarray(slog, np.int64),
            np.asarray(clog, np.int64), status)


def _periods_on_time(stamps: np.ndarray, lat_us: np.ndarray, status: list[dict]
                     ) -> tuple[int, int, dict, list[tuple[int, str]]]:
    """(periods answered on time, nominal periods, the plant's final counts, the missed
    windows with their cause) against the plant's schedule (see the module docstring).

    A missed window's cause is the plant's own account when its ``~/status`` lists the window
    (``misses``: late, overrun, late_overrun, skipped), else ``answer late`` (its sample was
    on time, the command reached the recorder after the window closed) or ``no sample in the
    bag``."""
    running = [s for s in status if 'schedule_origin_unix_ns' in s]
    final = status[-1] if status else {}
    if not running or 'periods' not in final:
        return 0, 0, final, []
    origin = int(running[-1]['schedule_origin_unix_ns'])
    period = round(float(final['period_s']) * 1e9)
    window = (stamps - origin) // period
    answer = stamps + np.where(np.isfinite(lat_us), lat_us * 1e3, np.inf)
    ok = answer < origin + (window + 1) * period
    served = set(np.unique(window[ok]).tolist())
    sampled = set(window.tolist())
    own = _plant_misses(status)
    nominal = int(final['periods'])
    missed = [(w, own.get(w) or ('answer late' if w in sampled else 'no sample in the bag'))
              for w in range(nominal) if w not in served]
    return len(served), nominal, final, missed


def _plant_misses(status: list[dict]) -> dict[int, str]:
    """Window -> kind of each period the plant's ``~/status`` reports missed
    (``misses``: ``window@ms kind ...``, ``window@ms skipped xN``)."""
    out: dict[int, str] = {}
    for s in status:
        for item in filter(None, s.get('misses', '').split('; ')):
            head, kind, *rest = item.split(' ')
            w = int(head.split('@')[0])
            count = int(rest[0][1:]) if kind == 'skipped' else 1
            for i in range(count):
                out[w + i] = 'plant ' + kind
    return out


def missed_note(missed: list[tuple[int, str]], period_s: float, first: int = 30) -> str:
    """The missed windows for a figure's note: counts by cause and the first ones with their
    time since the release."""
    if not missed:
        return 'no window missed'
    causes: dict[str, int] = {}
    for _, c in missed:
        causes[c] = causes.get(c, 0) + 1
    head = ', '.join(f'{c} {n}' for c, n in sorted(causes.items(), key=lambda x: -x[1]))
    items = '; '.join(f'{w * period_s:.2f} s {c}' for w, c in missed[:first])
    more = f' (and {len(missed) - first} more)' if len(missed) > first else ''
    return f'missed windows by cause: {head}; at: {items}{more}'


def _pair(stamps: np.ndarray, slog: np.ndarray, clog: np.ndarray, exact: bool
          ) -> tuple[np.ndarray, np.ndarray, str]:
    """Latencies [us] per speed sample: (from the stamp, from the recorder's receive time).

    ``exact`` (nothing lost): the k-th command answers the k-th sample. Otherwise each command
    is attributed to the latest sample received before it, and its first command answers a
    sample; a sample without one gets an infinite latency.
    """
    if exact:
        n = stamps.size
        return (clog[:n] - stamps) * 1e-3, (clog[:n] - slog) * 1e-3, 'by index'
    idx = np.searchsorted(slog, clog, side='right') - 1
    ok = idx >= 0
    idx, c = idx[ok], clog[ok]
    first, pos = np.unique(idx, return_index=True)
    lat = np.full(stamps.size, np.inf)
    latc = np.full(stamps.size, np.inf)
    lat[first] = (c[pos] - stamps[first]) * 1e-3
    latc[first] = (c[pos] - slog[first]) * 1e-3
    return lat, latc, 'attributed (messages lost)'


LOOPS = ('separate', 'composed', 'composed_fifo')
FIFO = {'rt.policy': 'fifo', 'rt.priority': 70, 'rt.lock_memory': True}
RECORDER_FIFO = ('-p', 'rt.policy:=fifo', '-p', 'rt.priority:=60')


def _loop_procs(loop: str, work: Path, bag: Path, rt: bool = False) -> tuple[dict, dict]:
    """(process name -> Popen, process name -> log) of one loop with its recorder; the plant
    starts paused, the controller in mode pid. ``rt`` (separate loop): plant and controller
    with :data:`FIFO` on every thread of their process, the recorder at SCHED_FIFO 60."""
    plant = {'clock': 'wall', 'paused': True}
    names = ('sim_plant', 'fstpid_controller') if loop == 'separate' else ('pmsm_loop',)
    logs = {n: work / f'{loop}_{n}.log' for n in ('recorder', *names)}
    rec_rt = RECORDER_FIFO if loop == 'composed_fifo' or rt else ()
    procs = {'recorder': start(_ros('recorder', '-p', f'output:={bag}', *rec_rt),
                               logs['recorder'])}
    if loop == 'separate':
        peer_rt = [x for k, v in FIFO.items() for x in ('-p', f'{k}:={str(v).lower()}')] \
            if rt else []
        procs['sim_plant'] = start(_ros('sim_plant', '-p', 'clock:=wall', '-p', 'paused:=true',
                                        *peer_rt), logs['sim_plant'])
        procs['fstpid_controller'] = start(_ros('fstpid_controller', '-p', 'mode:=pid',
                                                *peer_rt), logs['fstpid_controller'])
        return procs, logs
    import yaml

    if loop == 'composed_fifo':
        plant.update(FIFO)
    over = work / f'{loop}.overrides.yaml'
    over.write_text(yaml.safe_dump({
        '/**/sim_plant': {'ros__parameters': plant},
        '/**/fstpid_controller': {'ros__parameters': {'mode': 'pid'}}}))
    procs['pmsm_loop'] = start([str(VENV_BIN / 'pmsm_loop'), '--ros-args', '-r', f'__ns:={NS}',
                                '--params-file', str(CONFIG / 'sim_plant.yaml'),
                                '--params-file', str(CONFIG / 'fstpid_controller.yaml'),
                                '--params-file', str(over)], logs['pmsm_loop'])
    return procs, logs


def soak(duration: float, work: Path, loop: str = 'separate', rt: bool = False) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64

    sys.path.insert(0, str(ROOT / 'test'))
    from stress_kit import QOS, ParamClient

    bag = work / f'{loop}_bag'
    procs, logs = _loop_procs(loop, work, bag, rt)
    plant_log = logs['sim_plant' if loop == 'separate' else 'pmsm_loop']
    ctl_log = logs['fstpid_controller' if loop == 'separate' else 'pmsm_loop']
    # separate: the recorder and the controller read speed; composed: the recorder (the
    # controller is called by the loop thread)
    speed_readers = 2 if loop == 'separate' else 1
    rclpy.init()
    node = rclpy.create_node('soak_driver', namespace=NS)
    ex = SingleThreadedExecutor()
    ex.add_node(node)

    def spin_until(pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            ex.spin_once(timeout_sec=0.05)
        return bool(pred())

    from diagnostic_msgs.msg import DiagnosticStatus
    from pmsm_daq_bridge.ros_status import STATUS_QOS, status_values

    plant_status: dict = {}

    def matched() -> bool:
        # the plant's own writer matched with every speed reader (the graph of this process
        # can list a reader before the plant's participant has matched it: samples published
        # then reach nobody), the recorder's readers matched with the loop's writers, and the
        # recorder's snapshot of the controller's parameters taken (no first-use work left
        # for the run)
        rec = logs['recorder'].read_text(errors='replace')
        return (int(plant_status.get('speed_subscribers', 0)) >= speed_readers
                and ref.get_subscription_count() >= 2
                and all(f'publisher(s) on {NS}/{t}' in rec for t in ('speed', 'voltage_command'))
                and 'recorded the' in rec
                and 'ready' in ctl_log.read_text(errors='replace'))

    try:
        ref = node.create_publisher(Float64, 'speed_reference', QOS)
        load = node.create_publisher(Float64, 'load_torque', QOS)
        node.create_subscription(DiagnosticStatus, f'{NS}/sim_plant/status',
                                 lambda m: plant_status.update(status_values(m)), STATUS_QOS)
        if not spin_until(matched, 60.0):
            raise RuntimeError('graph not ready: ' + ' | '.join(
                f'{n}: {p.read_text(errors="replace")[-300:]}' for n, p in logs.items()))
        plant = ParamClient(node, f'{NS}/sim_plant', spin_until)
        ref.publish(Float64(data=40.0))
        spin_until(lambda: False, 0.5)
        assert plant.set({'paused': False})[0].successful
        t0 = time.monotonic()
        cpu0 = {n: cpu_rss(p.pid) for n, p in procs.items()}
        series = {n: [] for n in procs}
        rss_early: dict | None = None
        n_int = 10
        next_sample = t0 + duration / n_int
        last_cpu = {n: c for n, (c, _r) in cpu0.items()}
        last_t = t0
        k = 0
        while True:
            now = time.monotonic()
            if now - t0 >= duration:
                break
            # 2 s reference square wave, 5 s load steps (0 / 0.5 N m)
            phase = int((now - t0) // 2.0)
            if phase != k:
                k = phase
                ref.publish(Float64(data=80.0 if k % 2 else 40.0))
                load.publish(Float64(data=0.5 if int((now - t0) // 5.0) % 2 else 0.0))
            if rss_early is None and now - t0 >= 0.1 * duration:
                rss_early = {n: cpu_rss(p.pid)[1] for n, p in procs.items()}
            if now >= next_sample:
                for n, p in procs.items():
                    c, _r = cpu_rss(p.pid)
                    series[n].append(100.0 * (c - last_cpu[n]) / (now - last_t))
                    last_cpu[n] = c
                last_t = now
                next_sample += duration / n_int
            for n, p in procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f'{n} died: {logs[n].read_text(errors="replace")[-800:]}')
            ex.spin_once(timeout_sec=0.05)
        t_run = time.monotonic() - t0
        end = {n: cpu_rss(p.pid) for n, p in procs.items()}
        for n in procs:
            if len(series[n]) < n_int:
                series[n].append(100.0 * (end[n][0] - last_cpu[n]) / (t0 + t_run - last_t))
        assert plant.set({'paused': True})[0].successful
        spin_until(lambda: False, 1.0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        rc_rec = stop(procs['recorder'], 60.0)
        for n in reversed([n for n in procs if n != 'recorder']):
            stop(procs[n])
    text = plant_log.read_text(errors='replace')
    m = re.search(r'samples=(\d+) accepted=(\d+) clamped=(\d+) rejected=(\d+) stale=(\d+) '
                  r'holds=(\d+) overruns=(\d+) periods=(\d+) on_time=(\d+) late=(\d+) '
                  r'skipped=(\d+)', text)
    if m is None or rc_rec != 0:
        raise RuntimeError(f'no plant summary or recorder exit {rc_rec}: {text[-500:]}')
    published, overruns = int(m[1]), int(m[7])
    received = int(m[2]) + int(m[3]) + int(m[4])     # accepted + clamped + rejected
    stamps, slog, clog, status = _read_bag(bag)
    lost_speed = published - stamps.size
    lost_cmd = received - clog.size
    # a command in the bag before the first sample's deadline answers no sample (0 V the
    # controller sent before the run): paired by index it would shift every pair by one
    # (answers "before" their samples)
    early = int(np.searchsorted(clog, stamps[0])) if stamps.size else 0
    answers = clog[early:]
    lat_us, lat_ctl_us, paired = _pair(stamps, slog, answers, exact=lost_speed == 0
                                       and lost_cmd <= 0 and answers.size >= stamps.size)
    if early:
        paired += f' ({early} command(s) before the first sample left out)'
    cpu = {nm: 100.0 * (end[nm][0] - cpu0[nm][0]) / t_run for nm in procs}
    growth = sum(end[nm][1] - rss_early[nm] for nm in procs) if rss_early else math.nan
    on_time, nominal, final, missed = _periods_on_time(stamps, lat_us, status)
    rec_text = logs['recorder'].read_text(errors='replace')
    rec_m = re.search(r'rt\.threads process: ([^,\s]+)', rec_text)
    rec_rt = ('' if rec_m is None else f'; recorder: every thread {rec_m[1]}'
              + (' (refused in part: see its log)' if 'refused' in rec_text else ''))
    return dict(loop=loop, rec_rt=rec_rt, t_run=t_run, published=published, received=received,
                overruns=overruns, paired=paired, on_time=on_time, nominal=nominal, final=final,
                missed=missed,
                n_speed=int(stamps.size), n_cmd=int(clog.size), lost_speed=lost_speed,
                lost_cmd=lost_cmd, lat_us=lat_us, lat_ctl_us=lat_ctl_us, cpu=cpu,
                series=series, growth=growth, rss_end={nm: end[nm][1] for nm in procs},
                rss_early=rss_early, bag_mb=sum(f.stat().st_size for f in bag.glob('*')) / 2**20)


def complete() -> bool:
    """Every loop measured (PMSM_SOAK_LOOPS unset or naming them all)."""
    loops = os.environ.get('PMSM_SOAK_LOOPS')
    return loops is None or set(x.strip() for x in loops.split(',')) >= set(LOOPS)


def run() -> dict:
    duration = float(os.environ.get('PMSM_SOAK_S', '600'))
    loops = [x.strip() for x in os.environ.get('PMSM_SOAK_LOOPS', ','.join(LOOPS)).split(',')
             if x.strip()]
    unknown = sorted(set(loops) - set(LOOPS))
    if unknown:
        raise ValueError(f'PMSM_SOAK_LOOPS: unknown loop(s) {unknown}; have {list(LOOPS)}')
    out: dict = {}
    for loop in loops:
        with tempfile.TemporaryDirectory(prefix='pmsm_soak_') as tmp:
            r = soak(duration, Path(tmp), loop)
        out.update({f'{k}_{loop}': v for k, v in _figures(r).items()})
    return out


def rt_note(final: dict) -> str:
    """What the loop thread got (composed loop; '' for a plant of its own)."""
    if 'rt_policy' not in final:
        return ''
    refused = final.get('rt_refused') or 'nothing'
    return (f'; loop thread: policy {final.get("rt_policy")}, priority '
            f'{final.get("rt_priority")}, memory locked {final.get("rt_memory_locked")}, '
            f'refused {refused}')


def _figures(r: dict) -> dict:
    """The figures of one soak (names without the loop suffix)."""
    lat_all, latc_all = r['lat_us'], r['lat_ctl_us']
    within = 100.0 * float(np.mean(lat_all < 1000.0)) if lat_all.size else math.nan
    lat, latc = lat_all[np.isfinite(lat_all)], latc_all[np.isfinite(latc_all)]
    unanswered = int(lat_all.size - lat.size)
    load = os.getloadavg()
    where = (f'{r["loop"]} loop, {r["t_run"]:.0f} s at 1 kHz wall clock, recorder on, '
             f'2-core machine shared with other work (load average {load[0]:.1f}); '
             f'{r["n_speed"]} samples in the bag, pairing {r["paired"]}, {unanswered} without '
             f'an answer in the bag{rt_note(r["final"])}{r["rec_rt"]}')
    series = '; '.join(f'{n} ' + '/'.join(f'{v:.0f}' for v in s)
                       for n, s in r['series'].items())
    lost = int(max(r['lost_speed'], 0) + max(r['lost_cmd'], 0))
    f = r['final']
    plant = ', '.join(f'{k} {f.get(k, "?")}' for k in ('periods', 'on_time', 'late', 'overruns',
                                                       'skipped', 'missed', 'extra'))
    return {
        'soak_periods_on_time_percent': {
            'value': round(100.0 * r['on_time'] / r['nominal'], 3) if r['nominal'] else math.nan,
            'unit': '%',
            'note': f'periods answered within their 1 ms window over the nominal count '
                    f'({r["on_time"]} of {r["nominal"]}; a skipped period is a miss); '
                    f'the plant: {plant}; {where}; '
                    + missed_note(r['missed'], float(f.get('period_s', 1e-3)), 10)},
        'soak_plant_on_time_percent': {
            'value': (round(100.0 * int(f['on_time']) / int(f['periods']), 3)
                      if f.get('periods') else math.nan), 'unit': '%',
            'note': "the plant's own deadline account (~/status): periods whose work ended "
                    'within their window over the nominal count; '
                    + ('the work includes the answer, handed back in the loop thread'
                       if r['loop'] != 'separate' else
                       'the work is the model step and the sample (the answer arrives over '
                       'DDS: see soak_periods_on_time_percent)') + f'; {where}'},
        'soak_cycles_within_1ms_percent': {
            'value': round(within, 3), 'unit': '%',
            'note': f'command log time - speed stamp < 1 ms; {where}; plant overruns '
                    f'{r["overruns"]}; controller-only (both log times) '
                    f'{100.0 * float(np.mean(latc_all < 1000.0)):.3f} %'},
        'soak_latency_us_p50': {
            'value': round(float(np.percentile(lat, 50)), 1), 'unit': 'us',
            'note': f'sample deadline -> command received by the recorder; {where}'},
        'soak_latency_us_p99': {
            'value': round(float(np.percentile(lat, 99)), 1), 'unit': 'us',
            'note': f'sample deadline -> command received by the recorder; {where}; '
                    f'controller-only p99 {np.percentile(latc, 99):.0f} us'},
        'soak_latency_us_max': {
            'value': round(float(lat.max()), 1), 'unit': 'us',
            'note': f'worst cycle; {where}; controller-only max {latc.max():.0f} us'},
        'soak_lost_messages': {
            'value': lost, 'unit': 'msgs',
            'note': f'speed: plant published {r["published"]}, bag {r["n_speed"]}; commands: '
                    f'plant received {r["received"]}, bag {r["n_cmd"]}; {where}'},
        'soak_rss_growth_mb': {
            'value': round(r['growth'], 2), 'unit': 'MiB',
            'note': 'sum of RSS(end) - RSS(10 % of the run) over plant, controller, recorder; '
                    'end RSS ' + ', '.join(f'{n} {v:.0f}' for n, v in r['rss_end'].items())
                    + f' MiB; bag {r["bag_mb"]:.0f} MiB'},
        **{f'soak_cpu_percent_{n}': {
            'value': round(v, 1), 'unit': '% core',
            'note': f'mean over the run; per tenth of the run: {series}'
                    if n == 'recorder' else 'mean over the run (series: see '
                                            f'soak_cpu_percent_recorder_{r["loop"]})'}
           for n, v in r['cpu'].items()},
    }


if __name__ == '__main__':
    main(run)
