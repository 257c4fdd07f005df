"""Recorder benchmark: five loop topics at 1 kHz into an MCAP bag, then a rate ramp.

Processes (all inside the bench namespace): a load generator publishing five topics
(``speed`` JointState, ``voltage_command``, ``speed_reference``, ``load_torque``,
``sim_plant/applied_voltage`` Float64; reliable, keep-last 10 as on the loop) at ``R`` Hz each
with absolute 1 ms deadlines, and the ``recorder`` process (default parameters). Figures:

* recorder_lost_messages: published minus recorded (bag read back) over the main run of
  ``PMSM_BENCH_RECORDER_S`` seconds (default 600) at 1 kHz per topic;
* recorder_cpu_percent: recorder CPU time (user + system, /proc) / wall time over that run,
  in % of one core; baseline side by side: a raw subscriber that only counts the same five
  topics (no disk), ``raw_subscriber_cpu_percent``;
* recorder_max_msgs_per_s: total rate (all topics) of the highest ramp step with no loss;
  steps of ``PMSM_BENCH_RECORDER_RAMP_S`` seconds (default 10) at 1, 2, 4, 8, 16 kHz per
  topic. The achieved publish rate is reported too: when the generator cannot reach a step,
  the figure is a lower bound (said in the note).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from benchkit import VENV_BIN, CpuMeter, main, start, stop, wait_for_line

TOPICS = ['/pmsm/speed', '/pmsm/voltage_command', '/pmsm/speed_reference',
          '/pmsm/load_torque', '/pmsm/sim_plant/applied_voltage']

LOAD = r'''
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
rate, duration, subs = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
rclpy.init()
n = rclpy.create_node('bench_load')
q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
topics = TOPICS_PLACEHOLDER
pubs = [n.create_publisher(JointState if t.endswith('/speed') else Float64, t, q)
        for t in topics]
deadline = time.monotonic() + 20
while time.monotonic() < deadline and not all(p.get_subscription_count() >= subs
                                              for p in pubs):
    rclpy.spin_once(n, timeout_sec=0.01)
per_tick = max(1, int(round(rate / 1000.0)))
tick = per_tick / rate
count = 0
skipped = 0
t0 = time.monotonic()
t_next = t0
k = 0
js = JointState(name=['motor'], velocity=[0.0])
f = Float64()
while True:
    now = time.monotonic()
    if now - t0 >= duration:
        break
    if now < t_next:
        time.sleep(t_next - now)
    elif now - t_next > 0.005:
        # starved by the machine: resume the 1 ms grid instead of a catch-up burst, which
        # would overrun the keep-last-10 writer history of every reliable reader
        skipped += 1
        t_next = now
    for _ in range(per_tick):
        sec, ns = divmod(k, 1000)
        js.header.stamp.sec, js.header.stamp.nanosec = sec, ns * 1000000
        js.velocity[0] = float(k)
        pubs[0].publish(js)
        f.data = float(k)
        for p in pubs[1:]:
            p.publish(f)
        count += 1
        k += 1
    t_next += tick
elapsed = time.monotonic() - t0
print(json.dumps({'per_topic': count, 'elapsed': elapsed, 'skipped': skipped}), flush=True)
n.destroy_node()
rclpy.try_shutdown()
'''.replace('TOPICS_PLACEHOLDER', repr(TOPICS))

COUNTER = r'''
import sys, time
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
rclpy.init()
n = rclpy.create_node('bench_counter')
counts = {}
topics = TOPICS_PLACEHOLDER
for t in topics:
    counts[t] = 0
    def cb(data, _t=t):
        counts[_t] += 1
    n.create_subscription(JointState if t.endswith('/speed') else Float64, t, cb,
                          QoSProfile(depth=1000), raw=True)
ex = EventsExecutor()
ex.add_node(n)
print('ready', flush=True)
try:
    while rclpy.ok():
        ex.spin_once(timeout_sec=0.1)
except (KeyboardInterrupt, Exception):
    pass
print(sum(counts.values()), flush=True)
'''.replace('TOPICS_PLACEHOLDER', repr(TOPICS))


def _run_load(rate: float, duration: float, target: str, tmp: Path, tag: str) -> dict:
    """Start the target (recorder or counter), run the load, stop, return counts and CPU."""
    log = tmp / f'{tag}.log'
    bag = tmp / f'bag_{tag}'
    if target == 'recorder':
        cmd = [str(VENV_BIN / 'recorder'), '--ros-args', '-p', f'output:={bag}',
               '-p', 'record_all_pmsm:=false']
        ready = 'recording to'
    else:
        cmd = [sys.executable, '-c', COUNTER]
        ready = 'ready'
    proc = start(cmd, log)
    hung = []

    def dump() -> None:
        hung.append(True)
        os.killpg(proc.pid, signal.SIGUSR1)     # thread stacks into the log
        time.sleep(1)

    try:
        wait_for_line(log, ready, proc, 30)
        meter = CpuMeter(proc.pid)
        load = subprocess.run([sys.executable, '-c', LOAD, str(rate), str(duration), '1'],
                              capture_output=True, text=True, timeout=duration + 120)
        cpu_percent = meter.percent()
        if load.returncode != 0:
            raise RuntimeError(load.stderr[-2000:])
        res = json.loads(load.stdout.strip().splitlines()[-1])
    finally:
        stop(proc, 120, before_kill=dump)
        if hung:
            keep = Path(tempfile.gettempdir()) / f'bench_recorder_{tag}_hung.log'
            keep.write_text(log.read_text(errors='replace'))
            raise RuntimeError(f'{target} did not stop within 120 s of SIGINT (log: {keep})')
    published = res['per_topic'] * len(TOPICS)
    if target == 'recorder':
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())
        info = info['rosbag2_bagfile_information']
        recorded = sum(t['message_count'] for t in info['topics_with_message_count']
                       if t['topic_metadata']['name'] in TOPICS)
        # read the bag back, CRCs validated
        from mcap.reader import make_reader

        with open(next(bag.glob('*.mcap')), 'rb') as f:
            n_read = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages(
                topics=TOPICS))
        assert n_read == recorded, (n_read, recorded)
    else:
        recorded = int(log.read_text().strip().splitlines()[-1])
    return {'published': published, 'recorded': recorded, 'lost': published - recorded,
            'skipped': res['skipped'],
            'cpu_percent': cpu_percent,
            'achieved_per_s': published / res['elapsed'], 'elapsed': res['elapsed']}


def run() -> dict:
    duration = float(os.environ.get('PMSM_BENCH_RECORDER_S', '600'))
    ramp_s = float(os.environ.get('PMSM_BENCH_RECORDER_RAMP_S', '10'))
    out = {}
    with tempfile.TemporaryDirectory(prefix='bench_recorder_') as d:
        tmp = Path(d)
        load_before = os.getloadavg()[0]
        main = _run_load(1000.0, duration, 'recorder', tmp, 'main')
        load_main = os.getloadavg()[1]
        base = _run_load(1000.0, min(duration, 60.0), 'counter', tmp, 'counter')
        out['recorder_lost_messages'] = {
            'value': main['lost'], 'unit': 'messages',
            'note': f'5 topics x 1 kHz for {main["elapsed"]:.0f} s: {main["published"]} '
                    f'published, {main["recorded"]} in the bag (read back, CRCs validated); '
                    f'generator resynchronised {main["skipped"]} times after >5 ms stalls; '
                    f'machine load average {load_before:.1f} before, {load_main:.1f} (5 min) '
                    f'after, on 2 shared cores'}
        out['recorder_cpu_percent'] = {
            'value': round(main['cpu_percent'], 1), 'unit': '% of one core',
            'note': f'recorder process, 5 x 1 kHz, {main["elapsed"]:.0f} s run, 2-core VM'}
        out['raw_subscriber_cpu_percent'] = {
            'value': round(base['cpu_percent'], 1), 'unit': '% of one core',
            'note': f'baseline: raw subscriptions that only count, same load, '
                    f'{base["elapsed"]:.0f} s, lost {base["lost"]}'}
        best, best_note = 0.0, 'no step without loss'
        for per_topic in (1000.0, 2000.0, 4000.0, 8000.0, 16000.0):
            step = _run_load(per_topic, ramp_s, 'recorder', tmp, f'ramp{int(per_topic)}')
            nominal = per_topic * len(TOPICS)
            reached = step['achieved_per_s'] >= 0.95 * nominal
            print(f'  ramp {nominal:.0f} msg/s: achieved {step["achieved_per_s"]:.0f}, '
                  f'lost {step["lost"]}, cpu {step["cpu_percent"]:.0f} %', file=sys.stderr)
            if step['lost'] > 0:
                best_note += f'; first loss at {step["achieved_per_s"]:.0f} msg/s ' \
                             f'({step["lost"]} lost)'
                break
            best = step['achieved_per_s']
            best_note = (f'highest ramp step without loss ({ramp_s:.0f} s steps, '
                         f'5 topics)')
            if not reached:
                best_note += ': the load generator could not go faster (lower bound)'
                break
        out['recorder_max_msgs_per_s'] = {'value': round(best), 'unit': 'msg/s',
                                          'note': best_note}
    return out


if __name__ == '__main__':
    main(run)
