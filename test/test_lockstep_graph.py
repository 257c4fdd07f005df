"""Lockstep determinism through real processes: sim_plant + a command-answering process.

Two runs of the same inputs (a feedback law plus a chirp, measurement noise with a fixed seed)
must give the same sample sequence bit for bit, the second one with the machine loaded by
busy processes; and both must equal the plant core run offline with the same law.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.graph

N = 1500
NOISE, SEED = 0.005, 3

ANSWERER = r'''
import json, math, sys
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

n_max, out = int(sys.argv[1]), sys.argv[2]
rclpy.init()
node = rclpy.create_node('answerer', namespace='/pmsm')
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(Float64, 'voltage_command', qos)
got = []

def law(w, t):
    return 1.5 + 0.02 * (40.0 - w) + 0.8 * math.sin(2 * math.pi * 3.0 * t * (1 + t))

def on_speed(m):
    t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
    w = m.velocity[0]
    got.append([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, w])
    pub.publish(Float64(data=law(w, t)))

node.create_subscription(JointState, 'speed', on_speed, qos)
print('answerer ready', flush=True)
while rclpy.ok() and len(got) < n_max:
    rclpy.spin_once(node, timeout_sec=0.1)
with open(out, 'w') as f:
    json.dump([[s, w.hex()] for s, w in got], f)
print('answerer done', len(got), flush=True)
node.destroy_node()
rclpy.try_shutdown()
'''


def _law(w: float, t: float) -> float:
    return 1.5 + 0.02 * (40.0 - w) + 0.8 * math.sin(2 * math.pi * 3.0 * t * (1 + t))


def _run(procs, tmp_path: Path, tag: str, load: bool) -> list[tuple[int, float]]:
    script = tmp_path / 'answerer.py'
    script.write_text(ANSWERER)
    out = tmp_path / f'{tag}.json'
    hogs = []
    if load:
        hogs = [procs.start([sys.executable, '-c', 'while True: pass'], name=f'hog{i}')
                for i in range(2)]
    plant = procs.start(['sim_plant', '--ros-args', '-r', '__ns:=/pmsm', '-p', 'clock:=lockstep',
                         '-p', f'noise_std:={NOISE}', '-p', f'seed:={SEED}'],
                        name=f'sim_plant_{tag}')
    ans = procs.start([sys.executable, str(script), str(N), str(out)], name=f'answerer_{tag}')
    assert ans.wait_for(r'answerer done', 120.0), ans.output() + plant.output()
    ans.popen.wait(30)
    plant.stop()
    for h in hogs:
        h.stop()
    assert 'holds=0' in plant.output(), plant.output()[-2000:]
    return [(s, float.fromhex(w)) for s, w in json.loads(out.read_text())]


def _offline() -> list[tuple[int, float]]:
    from pmsm_daq_bridge.plant import Plant

    p = Plant(ts=1e-3, noise_std=NOISE)
    rng = np.random.default_rng(SEED)
    x = p.initial_state(1)
    out = []
    for k in range(N):
        w, _ = p.measure(x, 0.0, rng)
        out.append((k * 1_000_000, float(w[0])))
        applied, _ = p.command(np.array([_law(float(w[0]), k * 1e-3)]))
        x = p.advance(x, p.effective_input(applied))
    return out


def test_two_lockstep_runs_are_identical_even_under_load(procs, tmp_path):
    quiet = _run(procs, tmp_path, 'quiet', load=False)
    loaded = _run(procs, tmp_path, 'loaded', load=True)
    assert len(quiet) == N and len(loaded) == N
    assert [s for s, _ in quiet] == [k * 1_000_000 for k in range(N)]
    assert quiet == loaded
    assert quiet == _offline()
    # the law does something: the speed moves over a wide range
    w = np.array([v for _, v in quiet])
    assert w.max() - w.min() > 20.0
