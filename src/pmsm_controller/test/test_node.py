"""The fstpid_controller node, in-process on a private context: loop, parameters, watchdog."""

from __future__ import annotations

import math

import pytest
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                 reliability=ReliabilityPolicy.RELIABLE)


class Rig:
    """Controller under test plus a helper node playing the plant: stamps from 0 as a
    lockstep plant's, or (``wall_clock``) from the system time as a wall-clock plant's."""

    def __init__(self, ros, wall_clock: bool = False, **overrides):
        import time

        from pmsm_controller.fstpid_controller_node import FstpidController

        self.t0 = float(int(time.time())) if wall_clock else 0.0
        over = {'state_decimation': 1, 'stale_timeout': 5.0} | overrides
        self.ros = ros
        self.ctl = ros.add(FstpidController(
            context=ros.context, namespace='pmsm',
            parameter_overrides=[Parameter(k, value=v) for k, v in over.items()]))
        self.h = ros.node('plant_stub', namespace='pmsm')
        self.pub_speed = self.h.create_publisher(JointState, 'speed', QOS)
        self.pub_ref = self.h.create_publisher(Float64, 'speed_reference', QOS)
        self.cmds: list[float] = []
        self.states: list[dict] = []
        self.h.create_subscription(Float64, 'voltage_command',
                                   lambda m: self.cmds.append(m.data), QOS)
        self.h.create_subscription(Float64MultiArray, 'fstpid_controller/state',
                                   self._on_state, QOS)
        self.k = 0
        assert ros.spin_until(lambda: self.pub_speed.get_subscription_count() > 0
                              and self.pub_ref.get_subscription_count() > 0
                              and self.h.count_publishers('voltage_command') > 0, 5.0)

    def _on_state(self, m):
        names = m.layout.dim[0].label.split(',')
        self.states.append(dict(zip(names, m.data, strict=True)))

    def speed(self, v: float, period: float = 1e-3) -> None:
        msg = JointState()
        msg.name = ['motor']
        msg.velocity = [v]
        t = self.k * period
        msg.header.stamp.sec = int(self.t0) + int(t)
        msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9))
        self.k += 1
        self.pub_speed.publish(msg)

    def send(self, v: float, n_expect: int | None = None) -> float | None:
        n = len(self.cmds)
        self.speed(v)
        want = n + 1 if n_expect is None else n_expect
        self.ros.spin_until(lambda: len(self.cmds) >= want, 3.0)
        return self.cmds[-1] if len(self.cmds) > n else None

    def ref(self, v: float) -> None:
        n = len(self.states)
        self.pub_ref.publish(Float64(data=v))
        assert self.ros.spin_until(lambda: len(self.states) > n, 3.0)


def test_one_command_per_sample_and_state_layout(ros):
    rig = Rig(ros, kp=0.1, ki=0.0, kd=0.0)
    rig.ref(20.0)
    assert rig.states[-1]['reference'] == 20.0            # published on a new reference
    for _ in range(20):
        rig.send(5.0)
    assert len(rig.cmds) == 20
    assert rig.cmds[-1] == pytest.approx(0.1 * 15.0)
    ros.spin_until(lambda: len(rig.states) >= 21, 2.0)
    s = rig.states[-1]
    for f in ('t,reference,speed,error,p,i,d,kp_eff,ki_eff,kd_eff,u,saturated,stale,'
              'mode').split(','):
        assert f in s
    assert s['error'] == pytest.approx(15.0) and s['kp_eff'] == pytest.approx(0.1)
    assert s['dt'] == pytest.approx(1e-3) and s['stale'] == 0.0
    assert 0.0 < s['latency_us'] < 1e5


def test_parameter_refusals_give_reasons(ros):
    rig = Rig(ros)
    ctl = rig.ctl
    cases = [([Parameter('kp', value=-1.0)], 'out of range'),
             ([Parameter('mode', value='bang_bang')], 'unknown'),
             ([Parameter('u_max', value=4.0)], 'read-only'),
             ([Parameter('rules_file', value='/tmp/x.yaml')], 'read-only'),
             ([Parameter('tracking_tau', value=-1.0)], 'out of range'),
             ([Parameter('tracking_tau', value=1e-7)], 'derived from the gains'),
             ([Parameter('derivative_on', value='error'),
               Parameter('d_setpoint_weight', value=0.5)], 'd_setpoint_weight'),
             ([Parameter('i_min', value=2.0), Parameter('i_max', value=1.0)], 'i_min'),
             ([Parameter('i_max', value=float('nan'))], 'finite'),
             ([Parameter('executor', value='single')], 'read-only'),
             ([Parameter('ki', value=float('nan'))], 'out of range')]
    for params, why in cases:
        res = ctl.set_parameters_atomically(params)
        assert not res.successful, params
        assert why in res.reason.lower() or why in res.reason, res.reason
    assert ctl.get_parameter('kp').value == 0.05


def test_every_change_of_gains_or_mode_is_logged_once(ros):
    rig = Rig(ros)
    ctl = rig.ctl
    lines: list[str] = []

    class Log:
        def info(self, text, **kw):
            lines.append(text)

        def __getattr__(self, name):
            return lambda *a, **k: None

    ctl.get_logger = Log
    mode = ctl.get_parameter('mode').value
    other = 'off' if mode != 'off' else 'pid'
    assert ctl.set_parameters_atomically([Parameter('kp', value=0.2),
                                          Parameter('mode', value=other)]).successful
    assert lines == [f'parameters set: kp 0.05 -> 0.2, mode {mode!r} -> {other!r}'], lines
    assert ctl.set_parameters([Parameter('kp', value=0.2)])[0].successful   # no change
    assert not ctl.set_parameters([Parameter('kp', value=-1.0)])[0].successful  # refused
    assert ctl.set_parameters([Parameter('state_decimation', value=5)])[0].successful
    assert len(lines) == 1, lines


def test_limit_outside_the_dac_range_is_refused_at_start(ros):
    from pmsm_controller.fstpid_controller_node import FstpidController

    with pytest.raises(InvalidParameterValueException, match='u_max out of range'):
        FstpidController(context=ros.context, parameter_overrides=[
            Parameter('u_max', value=7.5)])


def test_atomic_gain_set_through_the_parameter_service_is_applied_in_one_sample(ros):
    rig = Rig(ros, kp=0.1, ki=1.0, kd=0.0, derivative_on='error')
    rig.ref(10.0)
    for _ in range(5):
        rig.send(0.0)
    cli = rig.h.create_client(SetParametersAtomically,
                              'fstpid_controller/set_parameters_atomically')
    req = SetParametersAtomically.Request()
    req.parameters = [Parameter(k, value=v).to_parameter_msg()
                      for k, v in (('kp', 0.2), ('ki', 3.0), ('kd', 0.001))]
    res = ros.call(cli, req)
    assert res is not None and res.result.successful
    n = len(rig.states)
    rig.send(0.0)
    ros.spin_until(lambda: len(rig.states) > n, 2.0)
    s = rig.states[-1]
    assert (s['kp_eff'], s['ki_eff'], s['kd_eff']) == pytest.approx((0.2, 3.0, 0.001))
    # Refused as a whole: one bad value, nothing changes.
    req.parameters = [Parameter(k, value=v).to_parameter_msg()
                      for k, v in (('kp', 0.3), ('ki', -3.0))]
    res = ros.call(cli, req)
    assert not res.result.successful and 'ki out of range' in res.result.reason
    assert rig.ctl.get_parameter('kp').value == 0.2


def test_mode_off_publishes_nothing_and_restarts_from_the_tracked_command(ros):
    rig = Rig(ros, kp=0.1, ki=5.0, mode='off')
    rig.ref(10.0)
    n0 = len(rig.states)
    for _ in range(5):
        rig.speed(0.0)
    ros.spin_until(lambda: len(rig.states) >= n0 + 5, 2.0)
    assert rig.cmds == []
    # Someone else drives the plant with 1.5 V; the controller follows it.
    rig.h.create_publisher(Float64, 'voltage_command', QOS).publish(Float64(data=1.5))
    assert ros.spin_until(lambda: rig.cmds == [1.5], 2.0)
    ros.spin_for(0.1)
    assert rig.ctl.set_parameters([Parameter('mode', value='pid')])[0].successful
    u = rig.send(0.0)
    assert u == pytest.approx(1.5, abs=1e-9)              # bumpless re-enable


def test_nan_samples_are_ignored_counted_and_answered_with_the_held_command(ros):
    rig = Rig(ros, kp=0.1, ki=0.0)
    rig.ref(10.0)
    u = rig.send(2.0)
    assert rig.send(math.nan) == u
    assert ros.spin_until(lambda: len(rig.states) == 3, 2.0)   # ref + one per sample
    n = len(rig.states)
    rig.pub_ref.publish(Float64(data=math.inf))
    ros.spin_for(0.1)
    assert len(rig.states) == n                           # bad reference ignored
    rig.send(2.0)
    ros.spin_until(lambda: len(rig.states) > n, 2.0)
    s = rig.states[-1]
    assert s['bad_speed'] == 1.0 and s['bad_reference'] == 1.0 and s['reference'] == 10.0


def test_stale_watchdog_zero_volts_then_bumpless_return(ros):
    rig = Rig(ros, wall_clock=True, kp=0.1, ki=20.0, stale_timeout=0.2)
    rig.ref(20.0)
    for _ in range(30):
        u = rig.send(5.0)
    assert u > 1.0
    n = len(rig.cmds)
    assert ros.spin_until(lambda: len(rig.cmds) > n, 2.0)  # the watchdog's command
    assert rig.cmds[-1] == 0.0
    assert ros.spin_until(lambda: rig.states and rig.states[-1]['stale'] == 1.0, 1.0)
    u = rig.send(5.0)
    assert ros.spin_until(lambda: rig.states[-1]['stale'] == 0.0, 1.0)
    # Restart from 0 V: only the integral increment of one sample, not the old output.
    assert 0.0 <= u <= 20.0 * 15.0 * 1e-3 + 1e-9


def test_samples_on_a_simulated_clock_are_never_stale_by_wall_time(ros):
    """A lockstep plant (its stamps count from 0) waits and pauses: the wall-clock watchdog
    leaves its samples alone, without use_sim_time or lockstep set (a lockstep run that
    stalled past stale_timeout got the watchdog's 0 V as the answer to its pending sample)."""
    rig = Rig(ros, kp=0.1, ki=20.0, stale_timeout=0.1)
    rig.ref(20.0)
    for _ in range(30):
        u = rig.send(5.0)
    assert u > 1.0
    n = len(rig.cmds)
    ros.spin_for(0.5)                       # five stale_timeouts of wall time
    assert len(rig.cmds) == n and not rig.ctl.ctl.stale
    assert rig.send(5.0) > 1.0              # where it was, not a return from 0 V


def test_stale_watchdog_follows_sim_time_under_use_sim_time(ros):
    """A lockstep plant that pauses stops /clock: no stale 0 V until sim time moves on."""
    from rosgraph_msgs.msg import Clock

    rig = Rig(ros, kp=0.1, ki=20.0, stale_timeout=0.2, use_sim_time=True)
    pub_clock = rig.h.create_publisher(Clock, '/clock', 10)
    assert ros.spin_until(lambda: pub_clock.get_subscription_count() > 0, 5.0)

    def clock(t: float) -> None:
        msg = Clock()
        msg.clock.sec = int(t)
        msg.clock.nanosec = int(round((t - int(t)) * 1e9))
        pub_clock.publish(msg)

    rig.ref(20.0)
    for k in range(30):
        clock(k * 1e-3)
        u = rig.send(5.0)
    assert u > 1.0
    n = len(rig.cmds)
    ros.spin_for(0.6)                       # three stale_timeouts of wall time, clock frozen
    assert len(rig.cmds) == n and rig.states[-1]['stale'] == 0.0
    clock(0.5)                              # sim time moves past the timeout, no sample
    assert ros.spin_until(lambda: len(rig.cmds) > n, 2.0)
    assert rig.cmds[-1] == 0.0
    assert ros.spin_until(lambda: rig.states[-1]['stale'] == 1.0, 1.0)


@pytest.mark.parametrize('lockstep', [False, True])
def test_a_hold_publishes_its_0v_only_without_a_lockstep_plant(ros, lockstep):
    """A second publisher of speed: held, 0 V. On the wall clock the 0 V goes out at once; a
    lockstep plant would take it for the answer to its pending sample (every later answer one
    sample late), so there the hold answers the next sample with 0 V instead."""
    rig = Rig(ros, wall_clock=True, kp=0.1, ki=20.0, plants=['plant_stub'], lockstep=lockstep)
    rig.ref(20.0)
    for _ in range(5):
        assert rig.send(5.0) > 0.0
    n = len(rig.cmds)
    rogue = ros.node('rogue_plant', namespace='pmsm')
    rogue.create_publisher(JointState, 'speed', QOS)
    assert ros.spin_until(lambda: rig.ctl.ctl.held is not None, 3.0)
    ros.spin_for(0.3)
    assert rig.cmds[n:] == ([] if lockstep else [0.0])
    assert rig.ctl.ctl.stale != lockstep       # lockstep: stale from the first held answer
    assert rig.send(5.0) == 0.0                      # held: the sample is answered with 0 V
    assert len(rig.cmds) == n + (1 if lockstep else 2)


def test_reset_service(ros):
    rig = Rig(ros, kp=0.0, ki=50.0)
    rig.ref(20.0)
    for _ in range(10):
        u = rig.send(0.0)
    assert u > 0.0
    cli = rig.h.create_client(Trigger, 'fstpid_controller/reset')
    res = ros.call(cli, Trigger.Request())
    assert res is not None and res.success
    assert rig.send(0.0) == 0.0                            # integral back to 0


def test_setpoint_weight_and_open_integral_limits_are_settable(ros):
    rig = Rig(ros, kp=0.1, ki=0.0)
    ok = rig.ctl.set_parameters_atomically([Parameter('setpoint_weight', value=0.0),
                                            Parameter('i_max', value=math.inf),
                                            Parameter('i_deadband', value=0.5),
                                            Parameter('tracking_tau', value=0.0)])
    assert ok.successful, ok.reason
    rig.ref(30.0)
    n = len(rig.states)
    rig.send(-5.0)                                          # P on the measurement: 0.5 V
    assert ros.spin_until(lambda: len(rig.states) > n, 2.0)
    assert rig.states[-1]['p'] == pytest.approx(0.5) and rig.cmds[-1] == pytest.approx(0.5)
    assert rig.ctl.ctl.values['i_max'] == math.inf


def test_reset_can_keep_the_integral(ros):
    rig = Rig(ros, kp=0.0, ki=10.0, reset_keeps_integral=True)
    rig.ref(20.0)
    for _ in range(10):
        u = rig.send(0.0)
    cli = rig.h.create_client(Trigger, 'fstpid_controller/reset')
    res = ros.call(cli, Trigger.Request())
    assert res is not None and res.success and 'integral kept' in res.message
    assert rig.send(0.0) == pytest.approx(u + 10.0 * 20.0 * 1e-3)


def test_samples_at_another_rate_than_rate_hz_show_on_the_state(ros):
    from pmsm_controller.speed_controller import RATE_WINDOW
    rig = Rig(ros, kp=0.01, rate_hz=1000.0)
    for _ in range(RATE_WINDOW + 2):              # a plant stamping at 100 Hz
        n = len(rig.cmds)
        rig.speed(1.0, period=0.01)
        assert ros.spin_until(lambda n=n: len(rig.cmds) > n, 3.0)
    assert ros.spin_until(lambda: rig.states and rig.states[-1]['measured_rate_hz'] > 0, 2.0)
    assert rig.states[-1]['measured_rate_hz'] == pytest.approx(100.0)
    assert rig.ctl.ctl.rate_mismatch
