"""sim_plant as a running node (in-process, private context): rate, safety, clocks."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from pmsm_common.drive import DRIVE
from pmsm_daq_bridge.plant import Plant
from pmsm_daq_bridge.ros_status import STATUS_LOG_QOS, status_values
from pmsm_daq_bridge.sim_plant_node import SimPlantNode
from rclpy.parameter import Parameter
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

NS = '/pmsm'


def stamp_ns(m) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def make(ros, **params) -> SimPlantNode:
    over = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(SimPlantNode(context=ros.context, namespace=NS, parameter_overrides=over))


@pytest.mark.parametrize('loop', ['timer', 'thread'])
def test_wall_clock_publishes_and_follows_the_command(ros, probe_factory, loop):
    # a long watchdog: a starved test process must not turn this into a watchdog test
    plant = make(ros, wall_loop=loop, command_timeout=5.0)
    probe = probe_factory('sim_plant', answer=lambda m: 2.0)
    target = 2.0 * DRIVE.model.static_gain * DRIVE.speed_per_volt
    assert ros.spin_until(lambda: len(probe.samples) >= 1500 and abs(
        probe.samples[-1].velocity[0] - target) < 5e-3 * target, 30.0)
    s = probe.samples
    assert all(m.name == ['motor'] and len(m.velocity) == 1 for m in s)
    stamps = np.array([stamp_ns(m) for m in s])
    assert np.all(np.diff(stamps) > 0)  # the achieved period is measured in bench/, not here
    assert plant.guard.counters.rejected == 0 and plant.guard.counters.clamped == 0


def test_wall_nan_clamp_and_watchdog(ros, probe_factory):
    plant = make(ros, command_timeout=2.0)  # NaN-only commands do not feed the watchdog
    probe = probe_factory('sim_plant')
    probe.answer = lambda m: 2.0
    assert ros.spin_until(lambda: probe.applied and probe.applied[-1] == pytest.approx(
        2.0, abs=2e-3), 10.0)
    # NaN / inf: rejected, counted, the last valid command held
    probe.answer = lambda m: math.nan if len(probe.samples) % 2 else math.inf
    n0 = len(probe.applied)
    assert ros.spin_until(lambda: plant.guard.counters.rejected >= 20, 5.0)
    held = probe.applied[n0 + 5:]
    assert held and all(v == pytest.approx(2.0, abs=2e-3) for v in held)
    # out of range: clamped to the DAC range and counted
    probe.answer = lambda m: 7.5
    assert ros.spin_until(lambda: probe.applied[-1] == 5.0, 5.0)
    assert plant.guard.counters.clamped > 0
    probe.answer = lambda m: -3.0
    assert ros.spin_until(lambda: probe.applied[-1] == 0.0, 5.0)
    probe.answer = lambda m: 3.0
    assert ros.spin_until(lambda: probe.applied[-1] == pytest.approx(3.0, abs=2e-3), 5.0)
    # commands stop: 0 V after command_timeout, a stale event; they return: back to 3 V
    assert probe.set_params(ros, command_timeout=0.05)[0].successful
    probe.answer = None
    stale0 = plant.guard.counters.stale_events
    assert ros.spin_until(lambda: probe.applied[-1] == 0.0, 5.0)
    assert plant.guard.counters.stale_events == stale0 + 1
    probe.answer = lambda m: 3.0
    assert ros.spin_until(lambda: probe.applied[-1] == pytest.approx(3.0, abs=2e-3), 5.0)
    # NaN load torque rejected too
    probe.pub_load.publish(Float64(data=math.nan))
    assert ros.spin_until(lambda: plant.load_rejected == 1, 5.0)
    assert plant.load == 0.0


def test_parameter_refusals_with_reasons(ros, probe_factory):
    plant = make(ros)
    probe = probe_factory('sim_plant')
    r = probe.set_params(ros, rate_hz=500.0)
    assert not r[0].successful and 'read-only' in r[0].reason
    r = probe.set_params(ros, u_max=10.0)
    assert not r[0].successful and 'read-only' in r[0].reason
    r = probe.set_params(ros, noise_std=5.0)
    assert not r[0].successful and 'out of range' in r[0].reason
    r = probe.set_params(ros, command_timeout=0.0)
    assert not r[0].successful and 'out of range' in r[0].reason
    r = probe.set_params(ros, load_gain=-0.5)
    assert not r[0].successful and 'load_gain' in r[0].reason
    r = probe.set_params(ros, hold_timeout=math.nan)
    assert not r[0].successful
    assert plant.plant.noise_std == 0.0
    r = probe.set_params(ros, noise_std=0.01, load_gain=1.5)
    assert all(x.successful for x in r)
    assert plant.plant.noise_std == 0.01 and plant.plant.load_gain == 1.5


def _lockstep_reference(n: int, u: float) -> np.ndarray:
    return Plant(ts=1e-3).simulate(np.full(n, u)).speed


def test_lockstep_answers_drive_the_loop_exactly(ros, probe_factory):
    plant = make(ros, clock='lockstep')
    probe = probe_factory('sim_plant', answer=lambda m: 1.0)
    assert ros.spin_until(lambda: len(probe.samples) >= 400, 15.0)
    plant.set_parameters([Parameter('paused', value=True)])
    ros.spin_for(0.1)
    s = probe.samples
    stamps = [stamp_ns(m) for m in s]
    assert stamps == [k * 1_000_000 for k in range(len(s))]
    speeds = np.array([m.velocity[0] for m in s])
    np.testing.assert_array_equal(speeds, _lockstep_reference(len(s), 1.0))
    assert plant.hold_timeouts == 0
    # /clock carries the sample times
    assert probe.clock[:len(s)] == stamps[:len(probe.clock)]
    assert len(probe.clock) >= len(s)


def test_lockstep_pause_at_resume_and_reset(ros, probe_factory):
    plant = make(ros, clock='lockstep', pause_at=0.1)
    probe = probe_factory('sim_plant', answer=lambda m: 1.0)
    assert ros.spin_until(lambda: plant.get_parameter('paused').value, 15.0)
    ros.spin_for(0.2)
    assert len(probe.samples) == 100                       # t = 0 .. 0.099 s
    assert stamp_ns(probe.samples[-1]) == 99_000_000
    assert plant.get_parameter('pause_at').value == -1.0
    r = probe.set_params(ros, paused=False)
    assert r[0].successful
    assert ros.spin_until(lambda: len(probe.samples) >= 200, 10.0)
    assert stamp_ns(probe.samples[100]) == 100_000_000
    # reset: at rest, sample time 0
    cli = probe.node.create_client(Trigger, f'{NS}/sim_plant/reset')
    n0 = len(probe.samples)
    resp = ros.call(cli, Trigger.Request())
    assert resp is not None and resp.success
    assert ros.spin_until(lambda: any(stamp_ns(m) == 0 for m in probe.samples[n0:]), 5.0)
    after = [m for m in probe.samples[n0:] if stamp_ns(m) == 0]
    assert after[0].velocity[0] == 0.0
    assert ros.spin_until(lambda: 0.0 in probe.applied, 5.0)


def test_lockstep_hold_timeout_and_sim_time_watchdog(ros, probe_factory):
    plant = make(ros, clock='lockstep', hold_timeout=0.01, command_timeout=0.005)
    probe = probe_factory('sim_plant')  # a command publisher that never answers
    probe.command(2.0)
    assert ros.spin_until(lambda: len(probe.samples) >= 20, 10.0)
    assert plant.hold_timeouts >= 18  # the first command may answer sample 0
    # the 2 V command counts for 5 ms of sample time, then the watchdog applies 0 V
    assert probe.applied[0] == pytest.approx(2.0, abs=2e-3)
    assert ros.spin_until(lambda: len(probe.applied) >= 10, 5.0)
    assert probe.applied[9] == 0.0
    assert plant.guard.counters.stale_events == 1


def test_load_torque_lowers_the_speed(ros, probe_factory):
    plant = make(ros, clock='lockstep', pause_at=0.5)
    probe = probe_factory('sim_plant', answer=lambda m: 2.0)
    assert ros.spin_until(lambda: plant.get_parameter('paused').value, 15.0)
    free = probe.samples[-1].velocity[0]
    probe.pub_load.publish(Float64(data=0.5))
    assert ros.spin_until(lambda: probe.loads == [0.5], 5.0)
    probe.set_params(ros, pause_at=1.0, paused=False)
    assert ros.spin_until(lambda: len(probe.samples) >= 1000, 15.0)
    drop = free - probe.samples[999].velocity[0]
    # T_L / B of the motor data (doc/plant.md), within the ADC step
    assert drop == pytest.approx(0.5 / 0.0462726, abs=0.2)


@pytest.mark.parametrize('loop', ['timer', 'thread'])
def test_shutdown_applies_zero_volts(ros, probe_factory, loop):
    plant = make(ros, wall_loop=loop)
    probe = probe_factory('sim_plant', answer=lambda m: 2.5)
    assert ros.spin_until(lambda: probe.applied and probe.applied[-1] > 2.4, 10.0)
    plant.stop()
    assert ros.spin_until(lambda: probe.applied[-1] == 0.0, 5.0)
    assert plant.applied == 0.0


def test_wall_reset_returns_to_rest(ros, probe_factory):
    plant = make(ros, command_timeout=5.0)
    probe = probe_factory('sim_plant', answer=lambda m: 2.0)
    assert ros.spin_until(lambda: probe.samples and probe.samples[-1].velocity[0] > 30.0, 20.0)
    probe.answer = None
    cli = probe.node.create_client(Trigger, f'{NS}/sim_plant/reset')
    n0 = len(probe.samples)
    resp = ros.call(cli, Trigger.Request())
    assert resp is not None and resp.success
    # at rest right after the reset, and 0 V applied (no command since)
    assert ros.spin_until(lambda: any(m.velocity[0] == 0.0 for m in probe.samples[n0:]), 5.0)
    assert ros.spin_until(lambda: probe.applied[-1] == 0.0, 5.0)
    assert plant.k < 10_000


def test_lockstep_physical_model_is_the_core_exactly(ros, probe_factory):
    """model:=physical in lockstep: the samples are PhysicalPlant.simulate's, bit for bit
    (so lockstep runs of it reproduce), load torque included."""
    from pmsm_daq_bridge.physical import PhysicalPlant

    plant = make(ros, clock='lockstep', model='physical', paused=True)
    assert plant.plant.kind == 'physical'
    probe = probe_factory('sim_plant', answer=lambda m: 2.0)
    probe.pub_load.publish(Float64(data=1.0))
    assert ros.spin_until(lambda: probe.loads == [1.0], 5.0)
    assert probe.set_params(ros, pause_at=0.3, paused=False)[0].successful
    assert ros.spin_until(lambda: plant.get_parameter('paused').value, 20.0)
    s = probe.samples
    assert len(s) == 300
    speeds = np.array([m.velocity[0] for m in s])
    ref = PhysicalPlant(ts=1e-3).simulate(np.full(len(s), 2.0), np.ones(len(s))).speed
    np.testing.assert_array_equal(speeds, ref)
    assert speeds[-1] == pytest.approx(2.0 * 21440.0 / 22044.0 * 10 * math.pi, rel=5e-3)


def test_wall_physical_model_follows_the_command(ros, probe_factory):
    make(ros, model='physical', command_timeout=5.0)
    probe = probe_factory('sim_plant', answer=lambda m: 2.0)
    target = 2.0 * 21440.0 / 22044.0 * 10 * math.pi
    assert ros.spin_until(lambda: len(probe.samples) >= 1000 and abs(
        probe.samples[-1].velocity[0] - target) < 5e-3 * target, 30.0)


def test_physical_model_bad_file_is_one_line(ros, tmp_path):
    bad = tmp_path / 'drive.yaml'
    bad.write_text('schema: 1\n')
    with pytest.raises(ValueError, match='missing section') as e:
        make(ros, model='physical', physical_drive=str(bad))
    assert '\n' not in str(e.value)


@pytest.mark.parametrize('loop', ['timer', 'thread'])
def test_wall_deadline_accounting_counts_an_overloaded_loop(ros, probe_factory, loop, capfd):
    # every 20th period the plant step takes 3.7 periods: that period overruns, the next two
    # windows pass without a sample (skipped) and the third is late or skipped; a loaded
    # machine can only add misses. A pause owes no periods.
    rate = 200.0
    plant = make(ros, wall_loop=loop, rate_hz=rate, command_timeout=5.0, status_period=0.1)
    step = plant.plant.advance_scalar
    stalls = []

    def slow_step(x, u):
        # four stalls, no more: a pause that came while a fifth was under way found its
        # period unaccounted (3 overruns counted against 4 stalls begun, in a loaded run)
        if plant.k % 20 == 19 and len(stalls) < 4:
            stalls.append(plant.k)
            time.sleep(3.7 / rate)
        return step(x, u)

    plant.plant.advance_scalar = slow_step
    status: list[DiagnosticStatus] = []
    probe = probe_factory('sim_plant', answer=lambda m: 1.0)
    probe.node.create_subscription(DiagnosticStatus, f'{NS}/sim_plant/status', status.append,
                                   STATUS_LOG_QOS)

    def accounted() -> bool:
        # the plant's own account has seen the four stalls and the periods they cost
        v = numbers(status[-1]) if status else {}
        return (len(stalls) >= 4 and v.get('overruns', 0) >= 4 and v.get('skipped', 0) >= 8
                and v.get('missed', 0) >= 16)

    assert ros.spin_until(accounted, 30.0), status[-1:] and numbers(status[-1])
    assert probe.set_params(ros, paused=True)[0].successful
    assert ros.spin_until(lambda: status and status[-1].message == 'paused', 5.0)
    paused = numbers(status[-1])
    assert paused['speed_subscribers'] == 1         # the probe
    ros.spin_until(lambda: False, 0.2)              # paused: nothing is owed
    plant.stop()
    assert ros.spin_until(lambda: status[-1].message == 'stopped', 5.0)
    v = numbers(status[-1])
    assert v['periods'] == paused['periods'] and v['skipped'] == paused['skipped']
    n = len(stalls)
    assert v['overruns'] >= n and v['skipped'] >= 2 * n and v['missed'] >= 4 * n
    assert v['periods'] == v['on_time'] + v['missed']
    assert v['periods'] == v['skipped'] + v['samples'] - v['extra']
    assert v['period_s'] == 1.0 / rate and v['work_max_s'] >= 3.7 / rate
    assert status[-1].name == f'{NS}/sim_plant'
    assert any(m.level == DiagnosticStatus.WARN for m in status)
    # the period's own time: the stalled model steps are the "write" (the command applied)
    wall = [w for w in map(numbers, status) if w.get('io_window_periods', 0) > 0]
    assert max(w['write_us_max'] for w in wall) >= 3.7e6 / rate
    assert v['io_us_max_all'] >= 3.7e6 / rate
    assert all(w['io_us_max'] >= w['io_us_mean'] > 0.0 for w in wall)
    # each miss is in a report: the stalled period's overrun, the windows it skipped
    log = [x for m in status for x in status_values(m).get('misses', '').split('; ') if x]
    assert sum(' overrun ' in x or ' late_overrun ' in x for x in log) >= n
    assert sum(' skipped x' in x for x in log) >= n - 1
    # the misses began with the first stall, and that is said once (they never stop for 10 s)
    assert v['miss_episodes'] == 1.0
    err = capfd.readouterr().err
    assert err.count('deadline misses began') == 1, err


def numbers(msg) -> dict:
    """The numeric values of a ~/status message."""
    out = {}
    for k, x in status_values(msg).items():
        try:
            out[k] = float(x)
        except ValueError:
            pass
    return out


def _answer(m) -> float:
    """A deterministic controller: a step at sample 10 (from the stamp, 100 Hz)."""
    return 2.0 if stamp_ns(m) >= 100_000_000 else 0.5


@pytest.mark.parametrize('model', ['lti', 'physical'])
def test_lockstep_io_delay_and_jitter_are_deterministic(ros, probe_factory, model):
    """Three lockstep plants at the USB-6008's timing (100 Hz, 2 ms +- 1 ms): the same io_seed
    gives the same samples, bit for bit, and the core's simulate gives them too; another seed
    gives others."""
    from pmsm_daq_bridge.physical import PhysicalPlant

    n = 120
    io = {'rate_hz': 100.0, 'io_delay': 0.002, 'io_jitter': 0.001}
    runs = {}
    for ns, seed in (('/a', 7), ('/b', 7), ('/c', 8)):
        over = [Parameter(k, value=v) for k, v in
                {'clock': 'lockstep', 'model': model, 'pause_at': n * 0.01, 'io_seed': seed,
                 **io}.items()]
        plant = ros.add(SimPlantNode(context=ros.context, namespace=ns,
                                     parameter_overrides=over))
        assert plant.delay_line is not None
        runs[ns] = (plant, probe_factory('sim_plant', ns=ns, answer=_answer))
    assert ros.spin_until(lambda: all(p.get_parameter('paused').value
                                      for p, _ in runs.values()), 60.0)
    speeds = {ns: np.array([m.velocity[0] for m in probe.samples])
              for ns, (_, probe) in runs.items()}
    for plant, probe in runs.values():
        assert len(probe.samples) == n and plant.hold_timeouts == 0
    np.testing.assert_array_equal(speeds['/a'], speeds['/b'])
    assert not np.array_equal(speeds['/a'], speeds['/c'])
    u = np.array([_answer(m) for m in runs['/a'][1].samples])
    core = (PhysicalPlant(ts=0.01, io_delay=0.002, io_jitter=0.001) if model == 'physical'
            else Plant(ts=0.01, io_delay=0.002, io_jitter=0.001))
    ref = core.simulate(u, io_rng=np.random.default_rng(7)).speed
    np.testing.assert_array_equal(speeds['/a'], ref)
    # the delay is there: the plain plant answers the same commands otherwise
    plain = (PhysicalPlant(ts=0.01) if model == 'physical' else Plant(ts=0.01)).simulate(u)
    assert not np.array_equal(speeds['/a'], plain.speed)


def test_io_delay_zero_is_todays_lockstep_plant(ros, probe_factory):
    plant = make(ros, clock='lockstep', io_delay=0.0, io_jitter=0.0, pause_at=0.3)
    assert plant.delay_line is None
    probe = probe_factory('sim_plant', answer=lambda m: 1.0)
    assert ros.spin_until(lambda: plant.get_parameter('paused').value, 15.0)
    speeds = np.array([m.velocity[0] for m in probe.samples])
    np.testing.assert_array_equal(speeds, _lockstep_reference(len(speeds), 1.0))


def test_io_jitter_beyond_the_delay_is_refused(ros):
    from pmsm_common.params import ParamError

    with pytest.raises(ParamError, match='io_jitter'):
        make(ros, io_delay=0.001, io_jitter=0.002)


def _unnamed_commander(plant) -> None:
    """As the commanders watch sees a voltage_command publisher whose node is not known yet
    (the watch's next poll of the real graph ends it: the newcomer is an allowed node)."""
    from pmsm_common.exclusive import UNKNOWN_NODE, Endpoint

    line = plant.watch.check.update([Endpoint(f'/{UNKNOWN_NODE}', bytes(range(16)))])
    assert plant.watch.conflict and not plant.watch.check.named
    plant._on_commanders(True, line)


def test_lockstep_stands_still_while_a_commander_is_not_named(ros, probe_factory):
    # A commander found late (its node named a moment after its endpoint) must not put 0 V on
    # the samples discovery's timing picked: the lockstep plant keeps the answers and goes on
    # once the newcomer is named, so the run is the one without it.
    plant = make(ros, clock='lockstep', commanders=['probe'], pause_at=0.6)
    probe = probe_factory('sim_plant', answer=lambda m: 1.0)
    assert ros.spin_until(lambda: len(probe.samples) >= 100, 15.0)
    plant.watch.timer.cancel()      # the newcomer is named when the watch polls again
    _unnamed_commander(plant)
    n0 = len(probe.samples)
    ros.spin_for(0.1)
    assert len(probe.samples) - n0 <= 2 and plant._deferred
    plant.watch.timer.reset()
    assert ros.spin_until(lambda: plant.get_parameter('paused').value, 15.0)
    ros.spin_for(0.1)
    assert plant.guard.blocked is None and plant.guard.counters.blocked_events == 1
    speeds = np.array([m.velocity[0] for m in probe.samples])
    assert speeds.size == 600
    np.testing.assert_array_equal(speeds, _lockstep_reference(600, 1.0))
    assert 0.0 not in probe.applied[1:600]


def test_lockstep_commander_named_foreign_or_never_named_gets_0v(ros, probe_factory):
    plant = make(ros, clock='lockstep', commanders=['probe'], hold_timeout=1.0)
    probe = probe_factory('sim_plant', answer=lambda m: 1.0)
    assert ros.spin_until(lambda: len(probe.samples) >= 100, 15.0)
    plant.watch.timer.cancel()      # the newcomer is never named
    _unnamed_commander(plant)
    n0 = len(probe.samples)
    ros.spin_for(0.1)
    assert len(probe.samples) - n0 <= 2 and plant._deferred
    # after hold_timeout the kept answer goes through the block: 0 V, and on
    assert ros.spin_until(lambda: len(probe.samples) >= n0 + 50, 5.0)
    assert plant.guard.blocked is not None
    assert ros.spin_until(lambda: len(probe.applied) >= n0 + 40, 5.0)
    assert probe.applied[n0 + 5:n0 + 40] == [0.0] * 35


@pytest.mark.parametrize('start', ['running', 'paused'])
def test_lockstep_sample_0_waits_for_the_commanders_speed_reader(ros, probe_factory, start):
    # A process whose voltage_command publisher is discovered before its speed subscription:
    # sample 0 must wait for the subscription, or that volatile sample never reaches it. So
    # must the resume of a plant started paused (a test or a driver starts it so): it used
    # to publish sample 0 at once (under load the controller never got it; the plant held).
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    other = Context()
    rclpy.init(context=other)
    commander = ex = None
    try:
        commander = Node('commander', namespace=NS, context=other)
        commander.create_publisher(Float64, 'voltage_command', qos)
        probe = probe_factory('sim_plant')
        # the commander's publisher discovered by this process (the plant shares its
        # participant) before the plant starts: the gate can only hold for a commander the
        # plant knows of, and the probe's own publisher and reader are ready at once
        seer = ros.node('seer', namespace=NS)
        assert ros.spin_until(lambda: seer.count_publishers(f'{NS}/voltage_command') >= 2, 15.0)
        plant = make(ros, clock='lockstep', paused=start == 'paused')
        assert ros.spin_until(lambda: plant.sub_cmd.get_publisher_count() >= 2
                              and plant.pub_speed.get_subscription_count() > 0, 15.0)
        if start == 'paused':
            assert probe.set_params(ros, paused=False)[0].successful
        ros.spin_for(0.3)
        assert plant.samples_published == 0 and probe.samples == []
        received = []
        commander.create_subscription(JointState, 'speed', received.append, qos)
        assert ros.spin_until(lambda: plant.samples_published > 0, 15.0)
        ex = rclpy.executors.SingleThreadedExecutor(context=other)
        ex.add_node(commander)
        deadline = time.monotonic() + 10.0
        while not received and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
            ros.spin_for(0.01)
        assert received and stamp_ns(received[0]) == 0
    finally:
        # destroyed whatever failed: a node left alive keeps its voltage_command publisher in
        # this process's graph, and every later lockstep plant of the session would wait for
        # that publisher's speed reader
        if ex is not None:
            ex.shutdown()
        if commander is not None:
            commander.destroy_node()
        rclpy.try_shutdown(context=other)


def test_lockstep_resume_sent_again_after_the_pause_at_pauses_again(ros, probe_factory):
    # a driver's resume ({pause_at, paused: false}, one request) sent again while its answer
    # is late: served after the plant paused itself at pause_at, it publishes nothing more
    plant = make(ros, clock='lockstep', paused=True)
    probe = probe_factory('sim_plant', answer=lambda m: 1.0)
    assert ros.spin_until(lambda: plant.pub_speed.get_subscription_count() > 0, 15.0)
    assert probe.set_params(ros, pause_at=0.1, paused=False)[0].successful
    assert ros.spin_until(lambda: len(probe.samples) >= 100
                          and plant.get_parameter('paused').value, 15.0)
    assert probe.set_params(ros, pause_at=0.1, paused=False)[0].successful
    ros.spin_for(0.3)
    assert len(probe.samples) == 100 and plant.get_parameter('paused').value
    assert plant.get_parameter('pause_at').value == -1.0 and plant.hold_timeouts == 0
