"""One commander at a time, through real processes (wall clock, the graph's config files).

A rogue node joins the running loop mid-run and publishes ``voltage_command``: the plant
holds 0 V from the moment it sees the rogue (a rogue's value applied for at most one command
timeout), names the node and its process in the log and on ``~/status``, and takes the
controller's commands again once the rogue is gone. A rogue ``speed`` publisher makes the
controller stale (0 V) until it leaves. The rogue publishes until the test has seen the
node's reaction and stops it (discovery on this loaded machine can take seconds).
"""

from __future__ import annotations

import re
import signal
import sys
import textwrap
import time
from pathlib import Path

import pytest
from pmsm_common.drive import DRIVE

sys.path.insert(0, str(Path(__file__).parent))
from test_faults_graph import (  # noqa: E402
    COMMAND_TIMEOUT,
    SLACK,
    _running,
    logged_after,
    near,
    probe,  # noqa: F401 - fixture
    start,
)

pytestmark = [pytest.mark.graph, pytest.mark.slow]

ROGUE_V = 4.5        # V: far from what the controller holds at 20 rad/s
ROGUE = textwrap.dedent('''
    import signal, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    topic, value, name = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name, namespace='/pmsm')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    speed = topic == 'speed'
    pub = node.create_publisher(JointState if speed else Float64, topic, qos)
    first = None
    end = time.monotonic() + 60.0
    while not stop and time.monotonic() < end:
        if speed:
            m = JointState(name=['motor'], position=[0.0], velocity=[value])
            m.header.stamp = node.get_clock().now().to_msg()
        else:
            m = Float64(data=value)
        pub.publish(m)
        if first is None:
            first = time.monotonic()
            print(f'first {first:.6f}', flush=True)
        time.sleep(0.005)
    print(f'last {time.monotonic():.6f}', flush=True)
    node.destroy_node()
    rclpy.shutdown()
''')


def _rogue(procs, tmp_path, topic: str, value: float, name: str):
    script = tmp_path / 'rogue.py'
    script.write_text(ROGUE)
    return procs.start([sys.executable, str(script), topic, str(value), name], name=name)


def _log(probe, proc, text: str, t_wall: float, timeout: float) -> float | None:  # noqa: F811
    """The wall stamp of ``proc``'s first log line with ``text`` after ``t_wall``; the probe
    spins meanwhile, so its receive times stay the messages' arrival times."""
    probe.spin_until(lambda: logged_after(proc, text, t_wall, 0.0) is not None, timeout)
    return logged_after(proc, text, t_wall, 0.0)


def _stop(probe, rogue) -> tuple[float, float]:  # noqa: F811
    """SIGINT the rogue (it leaves the graph cleanly); its first and last publish times."""
    rogue.signal(signal.SIGINT)
    assert probe.spin_until(lambda: rogue.popen.poll() is not None, 30.0)
    assert rogue.popen.returncode == 0, rogue.output()
    first = re.search(r'first (\d+\.\d+)', rogue.output())
    last = re.search(r'last (\d+\.\d+)', rogue.output())
    assert first and last, rogue.output()
    return float(first[1]), float(last[1])


def _wall(t_mono: float) -> float:
    """A monotonic time of this machine on the wall clock (log stamps, source timestamps)."""
    return t_mono + (time.time() - time.monotonic())


def test_rogue_commander_gets_zero_volts_until_it_leaves(procs, probe, tmp_path):  # noqa: F811
    plant = start(procs, 'sim_plant', 'clock:=wall')
    start(procs, 'fstpid_controller', 'mode:=pid')
    w = probe.watch
    _running(probe)
    t_wall = time.time()
    rogue = _rogue(procs, tmp_path, 'voltage_command', ROGUE_V, 'rogue')
    text = 'conflict on /pmsm/voltage_command: foreign publisher /pmsm/rogue'
    t_conflict = _log(probe, plant, text, t_wall, 60.0)
    assert t_conflict is not None, plant.output()[-2000:]
    # ~/status names it while it lasts
    st = probe.status('sim_plant', lambda s: '/pmsm/rogue' in s.get('foreign_commanders', ''),
                      10.0)
    assert st is not None and st['level'] != 0, st
    probe.spin_for(1.0)
    t_first, t_last = _stop(probe, rogue)
    # the log names the rogue's process (the low 16 bits of its pid, from its endpoint's GID)
    m = re.search(r'/pmsm/rogue \(host [0-9a-f]{4}, pid (\d+)\)', plant.output())
    assert m and int(m[1]) == rogue.popen.pid % 65536, (m and m[0], rogue.popen.pid)
    t_gone = _log(probe, plant, 'conflict on /pmsm/voltage_command gone', t_wall, 10.0)
    assert t_gone is not None, plant.output()[-2000:]
    # 0 V applied from the plant's conflict line (logged after the block) until the rogue
    # left, by the applied voltages' publish times (the plant's wall clock, as its log's): a
    # probe's receive times add its delivery delay, tens of ms on a loaded machine
    t0 = max(t_conflict, _wall(t_first)) + 2 * DRIVE.ts
    t1 = _wall(t_last)
    during = [v for t, v in w.applied_src if t0 < t < t1]
    bad = [(round(t - t0, 4), v) for t, v in w.applied_src if t0 < t < t1 and v != 0.0]
    assert len(during) > 100 and not bad, (bad[:5], bad[-5:], round(t1 - t0, 3),
                                           round(t_gone - t0, 3), round(_wall(t_first) - t0, 3))
    # the rogue's value applied, if ever, for less than one command timeout
    seen = [t for t, v in w.applied if v == ROGUE_V]
    assert not seen or seen[-1] - seen[0] < COMMAND_TIMEOUT + SLACK, (seen[0], seen[-1])
    st = probe.status('sim_plant', lambda s: s.get('foreign_commanders') == 'none', 10.0)
    assert st is not None and st['commander_conflicts'] == '1', st
    # and nothing else broke: the controller's commands are applied again
    assert probe.spin_until(lambda: near(w, 20.0), 15.0), 'the loop did not resume'


def test_rogue_speed_publisher_makes_the_controller_stale(procs, probe, tmp_path):  # noqa: F811
    start(procs, 'sim_plant', 'clock:=wall')
    ctl = start(procs, 'fstpid_controller', 'mode:=pid')
    w = probe.watch
    _running(probe)
    t_wall = time.time()
    rogue = _rogue(procs, tmp_path, 'speed', 0.0, 'rogue_plant')
    t_conflict = _log(probe, ctl, 'conflict on /pmsm/speed: foreign publisher /pmsm/rogue_plant',
                      t_wall, 60.0)
    assert t_conflict is not None, ctl.output()[-2000:]
    probe.spin_for(1.0)
    t_first, t_last = _stop(probe, rogue)
    # a rogue speed of 0 would make the PID push: the controller says 0 V instead, stale (by
    # publish time, from its conflict line, logged before the hold: one period of slack)
    t0 = max(t_conflict, _wall(t_first)) + 2 * DRIVE.ts
    t1 = _wall(t_last)
    during = [v for t, v in w.commands_src if t0 < t < t1]
    assert len(during) > 100 and all(v == 0.0 for v in during), sorted(set(during))[:10]
    fresh = [(round(t - t0, 4), s.get('stale')) for t, s in w.states_src
             if t0 < t < t1 and s.get('stale') != 1.0]
    assert not fresh, (fresh[:5], round(t1 - t0, 3))
    assert _log(probe, ctl, 'conflict on /pmsm/speed gone', t_wall, 10.0) is not None
    assert probe.spin_until(lambda: near(w, 20.0), 15.0), 'the loop did not resume'
