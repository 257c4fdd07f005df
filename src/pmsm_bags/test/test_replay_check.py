"""replay-check and metrics on synthetic runs (stand-in PI law: tests the replay machinery)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from pmsm_bags.bag import BagError
from pmsm_bags.recorded_run import (
    REFERENCE,
    SPEED,
    load_run,
    replay_check,
    run_metrics,
    segment_simulator,
)

sys.path.insert(0, str(Path(__file__).parent))
from bagkit import pi_law, tamper, without_topic, write_run  # noqa: E402

PI = segment_simulator(pi_law)


def test_lockstep_run_matches_exactly(tmp_path):
    bag = write_run(tmp_path / 'run', n=500, change_at=200)
    run = load_run(str(bag))
    assert run.lockstep and run.t.size == 500 and len(run.params) == 2
    res = replay_check(run, PI)
    assert res.ok and res.exact and res.compared == 500 and res.max_abs_diff == 0.0
    assert res.summary().startswith('match (exact): 500 commands')


def test_swapped_receive_order_is_paired_one_to_one(tmp_path):
    bag = write_run(tmp_path / 'run', n=300, swap=True)
    res = replay_check(load_run(str(bag)), PI)
    assert res.ok and res.compared == 300 and res.by_count and res.offset == 0


def test_first_sample_missing_is_an_alignment_offset(tmp_path):
    # the recorder missed sample 0 but has its answer: the replay from sample 1 cannot match
    # the controller (whose integral saw sample 0) under any alignment, and says so
    bag = write_run(tmp_path / 'run', n=300, drop_sample=0)
    run = load_run(str(bag))
    assert run.count_offsets() == [0, 1]
    res = replay_check(run, PI)
    assert not res.ok


def test_last_answer_missing_and_watchdog_command(tmp_path):
    bag = write_run(tmp_path / 'run', n=300, watchdog_after=199)
    run = load_run(str(bag))
    assert run.watchdog_commands().sum() == 1
    res = replay_check(run, PI)
    assert res.ok and res.compared == 200


def test_parameter_change_is_applied_where_recorded(tmp_path):
    bag = write_run(tmp_path / 'run', n=400, change_at=150)
    run = load_run(str(bag))
    run.params = run.params[:1]          # forget the change: samples from 150 on must differ
    res = replay_check(run, PI)
    assert not res.ok and res.first[0][0] == 150


def test_one_bit_off_is_a_mismatch_with_summary(tmp_path):
    bag = write_run(tmp_path / 'run', n=300)
    bad = tamper(bag, tmp_path / 'bad', 123, 1e-12)
    res = replay_check(load_run(str(bad)), PI)
    assert not res.ok
    out = res.summary()
    assert out.startswith('MISMATCH (exact): 300 commands compared, 1 differ')
    assert 'sample 123 t=0.123000 s' in out
    # the same bag within a stated tolerance passes
    assert replay_check(load_run(str(bad)), PI, exact=False, atol=1e-9).ok


def test_wall_clock_run_uses_tolerance(tmp_path):
    bag = write_run(tmp_path / 'run', n=200, lockstep=False)
    run = load_run(str(bag))
    assert not run.lockstep
    res = replay_check(run, PI)
    assert res.ok and not res.exact and res.atol == 1e-6
    bad = tamper(bag, tmp_path / 'bad', 10, 1e-3)
    assert not replay_check(load_run(str(bad)), PI).ok


def test_missing_parameters_are_a_bag_error(tmp_path):
    bag = write_run(tmp_path / 'run', n=100)
    nop = without_topic(bag, tmp_path / 'nop', '/parameter_events')
    with pytest.raises(BagError, match='no parameters of the controller') as err:
        replay_check(load_run(str(nop)), PI)
    assert len(str(err.value).splitlines()) == 1


def test_metrics_of_the_step(tmp_path):
    pytest.importorskip('pmsm_acs_tuner.metrics')
    bag = write_run(tmp_path / 'run', n=1500, ref=20.0, kp=0.02, ki=0.3)
    run = load_run(str(bag), required=(SPEED, REFERENCE))
    assert run.lockstep and run.t.size == 1500
    (step,) = run_metrics(run)
    assert step['reference'] == 20.0 and step['from'] == 0.0
    # the same metric computed directly on the simulated trace
    from pmsm_acs_tuner.metrics import step_metrics

    direct = step_metrics(run.speed, 20.0, 1e-3).row(0)
    for k in ('rise_time', 'overshoot_percent', 'iae'):
        assert step[k] == pytest.approx(direct[k], rel=1e-12)
    assert 0 < step['rise_time'] < 1.5


def test_metrics_need_the_reference(tmp_path):
    bag = write_run(tmp_path / 'run', n=50)
    noref = without_topic(bag, tmp_path / 'noref', '/pmsm/speed_reference')
    with pytest.raises(BagError, match='no messages on /pmsm/speed_reference'):
        load_run(str(noref), required=(SPEED, REFERENCE))


def test_recorded_parameters_are_the_last_in_force(tmp_path):
    from pmsm_bags.recorded_run import recorded_parameters

    bag = write_run(tmp_path / 'run', n=300, kp=0.05, ki=2.0, change_at=100)
    assert recorded_parameters(str(bag)) == {'kp': 0.1, 'ki': 2.0}
    with pytest.raises(BagError, match='no parameters of /pmsm/other'):
        recorded_parameters(str(bag), node='/pmsm/other')
    nop = without_topic(bag, tmp_path / 'nop', '/parameter_events')
    with pytest.raises(BagError, match='no messages on /parameter_events'):
        recorded_parameters(str(nop))


def _with_reference_t(msgs):
    """The messages with every ``~/state`` row given the ``reference_t`` column the node now
    publishes: the ``t`` of the first row that showed the reference in force, NaN for a row
    before the run's first sample (the node's reset clears its last stamp)."""
    from bagkit import TS, cdr
    from pmsm_bags.bag import BagMessage, decode

    first = min(m.publish_ns for m in msgs if m.topic == SPEED)
    out, shown, since = [], 0.0, float('nan')
    for m in msgs:
        if m.topic.endswith('/state'):
            row = decode('std_msgs/msg/Float64MultiArray', m.data)
            names = row.layout.dim[0].label.split(',')
            data = list(row.data)
            if data[names.index('reference')] != shown:
                shown = data[names.index('reference')]
                since = data[names.index('t')] if m.publish_ns > first else float('nan')
            dim = TS.types['std_msgs/msg/MultiArrayDimension'](
                label=','.join([*names, 'reference_t']), size=len(names) + 1,
                stride=len(names) + 1)
            layout = TS.types['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0)
            m = BagMessage(m.topic, m.log_ns, m.publish_ns, cdr(
                'std_msgs/msg/Float64MultiArray', layout=layout,
                data=np.array([*data, since])))
        out.append(m)
    return out


def _rewrite_with_late_samples(src, dst, drop_state: bool = False, lose_first_row: bool = False):
    """Copy a reference bag with the speed samples before Test 2's step recorded after the
    step's reference (a sample the reliable transport repaired late reaches the recorder
    after a reference published later): publish time = log time, as the recorder writes.
    ``lose_first_row``: the rows carry ``reference_t`` and the first one (published with the
    first reference) is not in the bag."""
    from pmsm_bags.bag import BagReader, BagWriter, decode

    with BagReader(src) as r:
        topics = {n: t.type for n, t in r.topics.items()}
        msgs = list(r.messages(list(topics)))
    if lose_first_row:
        msgs = _with_reference_t(msgs)
        first = next(m for m in msgs if m.topic.endswith('/state'))
        msgs = [m for m in msgs if m is not first]
    step_ref = [m for m in msgs if m.topic == REFERENCE][-1]
    late = []
    for m in msgs:
        if m.topic == SPEED:
            js = decode('sensor_msgs/msg/JointState', m.data)
            t = js.header.stamp.sec + 1e-9 * js.header.stamp.nanosec
            if 1.133 <= t < 1.5 and m.publish_ns < step_ref.publish_ns:
                late.append(m)
    assert len(late) > 300
    w = BagWriter(dst)
    for n, ty in topics.items():
        if not (drop_state and n.endswith('/state')):
            w.add_topic(n, ty)
    shift = {id(m): step_ref.publish_ns + 1000 + i for i, m in enumerate(late)}
    out = sorted(((shift.get(id(m), m.publish_ns), m) for m in msgs
                  if not (drop_state and m.topic.endswith('/state'))), key=lambda x: x[0])
    for ns, m in out:
        w.write(m.topic, m.data, ns, ns)
    w.close()


def test_references_are_placed_by_the_controllers_account_not_the_receive_order(tmp_path):
    src = Path(__file__).resolve().parents[3] / 'bags' / 'test2_pid'
    _rewrite_with_late_samples(src, tmp_path / 'late')
    res = replay_check(load_run(str(tmp_path / 'late')))
    assert res.ok and res.max_abs_diff == 0.0
    # without the controller's ~/state the receive order puts the step 367 samples early
    _rewrite_with_late_samples(src, tmp_path / 'nostate', drop_state=True)
    assert not replay_check(load_run(str(tmp_path / 'nostate'))).ok


def test_a_lost_reference_row_is_made_good_by_the_next_rows(tmp_path):
    # the row published with the first reference went out before the controller's writer had
    # matched the recorder: the next rows' reference_t still place both references
    src = Path(__file__).resolve().parents[3] / 'bags' / 'test2_pid'
    _rewrite_with_late_samples(src, tmp_path / 'lost', lose_first_row=True)
    res = replay_check(load_run(str(tmp_path / 'lost')))
    assert res.ok and res.max_abs_diff == 0.0
