"""The composed loop (``pmsm_loop``: sim_plant and fstpid_controller in one process, one loop
thread) as a real process on the wall clock: it runs, publishes the loop topics at its rate,
accepts its own nodes on the conflict watches, reports the deadline accounting, and the
plant's watchdog still gives 0 V when the controller part stops commanding."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest
import yaml
from pmsm_common.drive import DRIVE
from std_msgs.msg import Float64

sys.path.insert(0, str(Path(__file__).parent))
from stress_kit import GraphProbe  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

CONFIG = Path(__file__).resolve().parent.parent / 'src' / 'pmsm_bringup' / 'config'
COMMAND_TIMEOUT = 0.1           # s, sim_plant default
SLACK = 2 * DRIVE.ts + 0.05     # two loop periods + scheduling [s]
DEADLINE_KEYS = {'periods', 'on_time', 'missed', 'late', 'overruns', 'skipped'}


@pytest.fixture
def probe():
    p = GraphProbe()
    yield p
    p.close()


def start_loop(procs, tmp_path: Path):
    over = tmp_path / 'over.yaml'
    over.write_text(yaml.safe_dump({
        '/**/sim_plant': {'ros__parameters': {'clock': 'wall', 'status_period': 0.2,
                                              'commanders': ['fstpid_controller']}},
        '/**/fstpid_controller': {'ros__parameters': {'plants': ['sim_plant']}}}))
    args = ['pmsm_loop', '--ros-args', '-r', '__ns:=/pmsm']
    for f in (CONFIG / 'sim_plant.yaml', CONFIG / 'fstpid_controller.yaml', over):
        args += ['--params-file', str(f)]
    return procs.start(args, name='pmsm_loop')


def test_composed_loop_runs_publishes_and_falls_back_to_0v(procs, probe, tmp_path):
    proc = start_loop(procs, tmp_path)
    w = probe.watch
    assert probe.spin_until(lambda: len(w.speeds) > 200 and len(w.commands) > 200
                            and len(w.applied) > 200 and len(w.states) > 10, 40.0), \
        proc.output()[-2000:]
    # both nodes under their usual names, with their services
    names = {n for n, _ in probe.node.get_node_names_and_namespaces()}
    assert {'sim_plant', 'fstpid_controller'} <= names
    assert probe.trigger('fstpid_controller/reset') is not None
    # the reference is followed through the direct loop
    ref = 20.0
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline:
        probe.pub_ref.publish(Float64(data=ref))
        if probe.spin_until(lambda: any(s.get('reference') == ref for _, s in w.states[-5:]),
                            0.3):
            break
    assert probe.spin_until(lambda: len(w.speeds) > 100 and all(
        abs(v - ref) < 0.2 * ref for _, _, v in w.speeds[-100:]), 15.0), w.speeds[-3:]
    # its rate: the sample stamps advance by the period (median over a second of samples)
    stamps = [s for _, s, _ in w.speeds[-1000:]]
    d = sorted(b - a for a, b in zip(stamps, stamps[1:], strict=False))
    assert d[len(d) // 2] == pytest.approx(DRIVE.ts, rel=0.2)
    # one command per sample: no DDS echo of the commands applied twice, no foreign commander
    st = probe.status('sim_plant', lambda v: v.get('loop') == 'composed'
                      and int(v.get('periods', 0)) > 500)
    assert st is not None, proc.output()[-2000:]
    assert DEADLINE_KEYS <= set(st)
    assert st['foreign_commanders'] == 'none' and st['commander_conflicts'] == '0'
    assert 'rt_policy' in st and st['rt_refused'] == ''
    assert not any(s.get('stale') for _, s in w.states[-20:])
    # the controller part stops commanding (mode off): the plant's watchdog gives 0 V
    pc = probe.params('fstpid_controller')
    n_applied = len(w.applied)
    t_off = time.monotonic()
    assert all(r.successful for r in pc.set({'mode': 'off'}))
    assert probe.spin_until(lambda: any(v == 0.0 for _, v in w.applied[n_applied:]), 5.0)
    t_zero = next(t for t, v in w.applied[n_applied:] if v == 0.0)
    assert t_zero - t_off < COMMAND_TIMEOUT + SLACK + 0.5   # a safety reaction, bounded
    st = probe.status('sim_plant', lambda v: v.get('watchdog_zero') == 'true')
    assert st is not None and int(st['watchdog_events']) >= 1
    assert proc.stop() == 0
    assert 'stopped: 0 V applied' in proc.output()
