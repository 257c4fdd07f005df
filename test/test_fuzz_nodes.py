"""Generated bad input on running nodes (hypothesis): the controller and the plant, in-process.

Every topic a node subscribes gets random values, NaN, inf, huge and negative numbers (and
malformed samples); every parameter gets random values of every ROS type through the standard
parameter services, over the wire. Asserted each example: the node still works (a sample is
still answered / the plant still publishes), every command published and every voltage
applied stays inside ``[u_min, u_max]``, every refused parameter set says why, and no
callback raised (an exception in a callback would leave the executor's spin_once).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from pmsm_common.drive import DRIVE
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

sys.path.insert(0, str(Path(__file__).parent))
from stress_kit import QOS, U_MAX, U_MIN, ParamClient, attach_probe  # noqa: E402

(K_RAD,), DEN = DRIVE.model_rad()      # the Table 1 model [rad/s per V]
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])

SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, -0.0, 0.0, 5e-324, -5e-324, 1e-300,
           -1.0, 5.0, 5.0000001, -1e6, 1e6, 2.0**63]
floats = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-1e4, 1e4))
ints = st.one_of(st.sampled_from([0, -1, 1, 2**63 - 1, -2**63, 2**31, -2**31]),
                 st.integers(-2**63, 2**63 - 1))
values = st.one_of(floats, ints, st.booleans(), st.text(max_size=12),
                   st.lists(floats, max_size=4), st.lists(ints, min_size=1, max_size=3),
                   st.lists(st.text(max_size=5), max_size=3),
                   st.lists(st.booleans(), min_size=1, max_size=3))


def _names(node) -> list[str]:
    return sorted(n for n in node._parameters if n != 'use_sim_time') + ['use_sim_time',
                                                                          'no_such_param']


def _check_results(results, asked) -> None:
    for r, a in zip(results, asked, strict=True):
        assert r.successful or r.reason.strip(), f'refused without a reason: {a}'


# --------------------------------------------------------------------------- controller


class CtlRig:
    def __init__(self, ros) -> None:
        from pmsm_controller.fstpid_controller_node import FstpidController

        self.ros = ros
        self.ctl = ros.add(FstpidController(
            context=ros.context, namespace='/pmsm',
            parameter_overrides=[Parameter('kp', value=0.5), Parameter('ki', value=5.0),
                                 Parameter('state_decimation', value=1)]))
        self.h = ros.node('fuzz_probe')
        self.watch = attach_probe(self.h)
        self.pub_speed = self.h.create_publisher(JointState, '/pmsm/speed', QOS)
        self.pub_ref = self.h.create_publisher(Float64, '/pmsm/speed_reference', QOS)
        self.params = ParamClient(self.h, '/pmsm/fstpid_controller', ros.spin_until)
        self.names = _names(self.ctl)
        self.t = 0.0
        assert ros.spin_until(lambda: self.pub_speed.get_subscription_count() > 0
                              and self.pub_ref.get_subscription_count() > 0, 5.0)

    def sample(self, v: list[float], stamp: float | None = None) -> None:
        m = JointState()
        m.name = ['motor']
        m.velocity = v
        self.t += 1e-3
        t = self.t if stamp is None else stamp
        if math.isfinite(t):
            sec = int(min(max(math.floor(t), 0), 2**31 - 1))
            m.header.stamp.sec = sec
            m.header.stamp.nanosec = int(min(max((t - sec) * 1e9, 0), 999_999_999))
        self.pub_speed.publish(m)

    def answers(self) -> bool:
        """A valid sample after the others is answered with one in-range command."""
        n = len(self.watch.commands)
        self.sample([10.0])
        ok = self.ros.spin_until(lambda: len(self.watch.commands) > n, 3.0)
        return ok and U_MIN <= self.watch.commands[-1][1] <= U_MAX


def _ctl(ros) -> CtlRig:
    if not hasattr(ros, '_ctl_rig'):
        ros._ctl_rig = CtlRig(ros)
    return ros._ctl_rig


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(['speed', 'speed_reference', 'speed_bad_stamp',
                                           'speed_shape']), floats, floats),
                min_size=1, max_size=12))
def test_controller_topics(ros, actions):
    rig = _ctl(ros)
    c0 = len(rig.watch.commands)
    for what, v, t in actions:
        if what == 'speed':
            rig.sample([v])
        elif what == 'speed_bad_stamp':
            rig.sample([v], stamp=t)
        elif what == 'speed_shape':
            rig.sample([] if v != v else [v, t, v])
        else:
            rig.pub_ref.publish(Float64(data=v))
    ros.spin_for(0.02)
    assert rig.answers(), 'the controller stopped answering'
    bad = rig.watch.commands_outside(start=c0)
    assert not bad, bad[:5]


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 1000), values), min_size=1, max_size=4),
       st.booleans())
def test_controller_parameters(ros, sets, atomic):
    rig = _ctl(ros)
    c0 = len(rig.watch.commands)
    asked = {rig.names[i % len(rig.names)]: v for i, v in sets}
    if atomic:
        r = rig.params.set_atomically(asked)
        _check_results([r], [asked])
    else:
        _check_results(rig.params.set(asked), list(asked.items()))
    # whatever was accepted: back to a running law, then one sample must be answered in range
    rig.params.set_atomically({'mode': 'pid', 'stale_timeout': 5.0})
    rig.sample([10.0, 1.0])
    assert rig.answers(), 'the controller stopped answering'
    assert not rig.watch.commands_outside(start=c0), rig.watch.commands_outside(start=c0)[:5]
    assert rig.params.get(['u_min', 'u_max']) == {'u_min': U_MIN, 'u_max': U_MAX}


# --------------------------------------------------------------------------- plant


class PlantRig:
    def __init__(self, ros) -> None:
        from pmsm_daq_bridge.sim_plant_node import SimPlantNode

        self.ros = ros
        self.plant = ros.add(SimPlantNode(
            context=ros.context, namespace='/pmsm',
            parameter_overrides=[Parameter('rate_hz', value=200.0)]))
        self.h = ros.node('fuzz_plant_probe')
        self.watch = attach_probe(self.h)
        self.pub_cmd = self.h.create_publisher(Float64, '/pmsm/voltage_command', QOS)
        self.pub_load = self.h.create_publisher(Float64, '/pmsm/load_torque', QOS)
        self.params = ParamClient(self.h, '/pmsm/sim_plant', ros.spin_until)
        self.names = _names(self.plant)
        assert ros.spin_until(lambda: self.pub_cmd.get_subscription_count() > 0
                              and self.pub_load.get_subscription_count() > 0
                              and len(self.watch.applied) > 2, 5.0)

    def alive(self) -> bool:
        n, s = len(self.watch.applied), len(self.watch.speeds)
        return self.ros.spin_until(lambda: len(self.watch.applied) > n + 2
                                   and len(self.watch.speeds) > s + 2, 3.0)


def _plant(ros) -> PlantRig:
    if not hasattr(ros, '_plant_rig'):
        ros._plant_rig = PlantRig(ros)
    return ros._plant_rig


@pytest.fixture
def stop_plant(ros):
    yield
    if hasattr(ros, '_plant_rig'):
        ros._plant_rig.plant.stop()


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(['voltage_command', 'load_torque']), floats),
                min_size=1, max_size=15))
@example([('load_torque', 1e308)])        # once overflowed the state and killed the plant
@example([('voltage_command', 1e308), ('load_torque', -1e308)])
def test_plant_topics(ros, stop_plant, actions):
    rig = _plant(ros)
    a0 = len(rig.watch.applied)
    for what, v in actions:
        (rig.pub_cmd if what == 'voltage_command' else rig.pub_load).publish(Float64(data=v))
    assert rig.alive(), 'the plant stopped publishing'
    bad = rig.watch.applied_outside(start=a0)
    assert not bad, bad[:5]
    speeds = [v for _, _, v in rig.watch.speeds[-3:]]
    assert all(math.isfinite(v) and abs(v) <= rig.plant.plant.max_speed + 1e-9 for v in speeds)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 1000), values), min_size=1, max_size=4),
       st.booleans())
def test_plant_parameters(ros, stop_plant, sets, atomic):
    rig = _plant(ros)
    a0 = len(rig.watch.applied)
    asked = {rig.names[i % len(rig.names)]: v for i, v in sets}
    if atomic:
        _check_results([rig.params.set_atomically(asked)], [asked])
    else:
        _check_results(rig.params.set(asked), list(asked.items()))
    rig.params.set_atomically({'paused': False, 'pause_at': -1.0})
    rig.pub_cmd.publish(Float64(data=2.0))
    assert rig.alive(), 'the plant stopped publishing'
    assert not rig.watch.applied_outside(start=a0), rig.watch.applied_outside(start=a0)[:5]
    assert rig.params.get(['u_min', 'u_max']) == {'u_min': U_MIN, 'u_max': U_MAX}


# --------------------------------------------------------------------------- tuner


class TunerRig:
    """The tuner on its own multi-threaded executor (as in its main), the controller and a
    probe on the fixture's executor, all on the fixture's private context."""

    def __init__(self, ros) -> None:
        import threading

        from pmsm_acs_tuner.acs_tuner_node import AcsTunerNode
        from pmsm_controller.fstpid_controller_node import FstpidController
        from rclpy.executors import MultiThreadedExecutor

        self.ros = ros
        self.ctl = ros.add(FstpidController(context=ros.context, namespace='/pmsm'))
        self.tuner = AcsTunerNode(context=ros.context, namespace='/pmsm', parameter_overrides=[
            Parameter('acs.ants', value=2), Parameter('acs.iterations', value=1),
            Parameter('loop.horizon', value=0.05), Parameter('controller_timeout', value=2.0)])
        self.ex = MultiThreadedExecutor(num_threads=3, context=ros.context)
        self.ex.add_node(self.tuner)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.h = ros.node('fuzz_tuner_probe')
        self.params = ParamClient(self.h, '/pmsm/acs_tuner', ros.spin_until)
        self.ctl_params = ParamClient(self.h, '/pmsm/fstpid_controller', ros.spin_until)
        from std_srvs.srv import Trigger

        self.tune_cli = self.h.create_client(Trigger, '/pmsm/acs_tuner/tune')
        self.names = _names(self.tuner)
        self.successes = 0

    def _spin(self) -> None:
        while not self.stop.is_set() and self.ros.context.ok():
            self.ex.spin_once(timeout_sec=0.05)

    def tune(self):
        from std_srvs.srv import Trigger

        return self.ros.call(self.tune_cli, Trigger.Request(), 60.0)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.ex.remove_node(self.tuner)
        self.tuner.destroy_node()
        self.ex.shutdown(timeout_sec=1.0)


@pytest.fixture
def tuner_rig(ros):
    rig = TunerRig(ros)
    yield rig
    rig.close()


model_coeffs = st.lists(st.one_of(floats, st.sampled_from([0.0, K_RAD, *DEN[1:]])),
                        min_size=0, max_size=4)


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, 1000), values), min_size=0, max_size=3),
       model_coeffs, model_coeffs)
@example([], [K_RAD], DEN)           # Table 1: a tune that runs (two candidates: may be refused)
@example([], [math.nan], DEN)
@example([], [K_RAD], [DEN[0], -DEN[1], DEN[2]])    # unstable
def test_tuner_parameters_and_tune(ros, tuner_rig, sets, num, den):
    import json

    rig = tuner_rig
    asked = {rig.names[i % len(rig.names)]: v for i, v in sets}
    asked.update({'model.num': [float(x) for x in num] or [0.0],
                  'model.den': [float(x) for x in den] or [0.0]})
    for name, value in asked.items():          # one by one: each refusal must say why
        _check_results(rig.params.set({name: value}), [(name, value)])
    rig.params.set_atomically({'acs.ants': 2, 'acs.iterations': 1, 'loop.horizon': 0.05,
                               'loop.ts': 0.001})        # keep every tune short
    gains_before = rig.ctl_params.get(['kp', 'ki', 'kd'])
    res = rig.tune()
    assert res is not None, 'the tuner did not answer'
    body = json.loads(res.message)
    gains_after = rig.ctl_params.get(['kp', 'ki', 'kd'])
    if res.success:
        assert body['applied'] and all(math.isfinite(g) and g >= 0 for g in gains_after.values())
        tuner_rig.successes += 1
    else:
        assert body.get('reason', '').strip(), body
        assert gains_after == gains_before, 'a failed tune changed the gains'


def test_tuner_table1_tune_applies_gains(ros, tuner_rig):
    """The success branch above is real: a tune on the Table 1 model sets the gains."""
    import json

    rig = tuner_rig
    assert all(r.successful for r in rig.params.set({'model.num': [K_RAD], 'model.den': DEN}))
    # a colony large enough to find passing gains (with two candidates the tune is refused);
    # the rig has no plant to verify the gains on
    assert all(r.successful for r in rig.params.set({'acs.ants': 10, 'acs.iterations': 8,
                                                     'verify.enabled': False}))
    before = rig.ctl_params.get(['kp', 'ki', 'kd'])
    res = rig.tune()
    assert res is not None and res.success, res
    body = json.loads(res.message)
    after = rig.ctl_params.get(['kp', 'ki', 'kd'])
    assert after == pytest.approx({k: body['gains'][k] for k in ('kp', 'ki', 'kd')})
    assert after != before
