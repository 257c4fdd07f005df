"""drift_watch with real nodes in-process: the physical drive (sim_plant) under the controller,
its load inertia tripled while it runs; detection, re-identification, the proposal or the
verified retune, /diagnostics; a change it cannot handle gives ERROR and 0 V."""

from __future__ import annotations

import json
import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from pmsm_common.drive import DRIVE
from pmsm_common.ros_diagnostics import DIAGNOSTICS_QOS, ERROR, WARN, diagnostic_values, level_of
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

NS = '/pmsm'
GAINS = {'kp': 0.005, 'ki': 1.0, 'kd': 0.0}     # pmsm_bringup.experiments.drift_run.GAINS
R0 = 2.0 * DRIVE.speed_per_volt


class Stepper:
    """The drive at work: the reference r0 +- 10 % from 0.25 s on, flipped every 0.5 s of
    sample time (the speed samples' stamps)."""

    def __init__(self, ros, add) -> None:
        from rclpy.node import Node

        self.node = add(Node('stepper', namespace=NS, context=ros.context))
        self.pub = self.node.create_publisher(Float64, 'speed_reference', QoSProfile(depth=10))
        self.node.create_subscription(JointState, 'speed', self._on, QoSProfile(depth=100))
        self.level = None
        self.samples = 0

    def _on(self, msg: JointState) -> None:
        self.samples += 1
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        k = int((t - 0.25) // 0.5)
        level = R0 if t < 0.25 else R0 * (1.1 if k % 2 == 0 else 0.9)
        if level != self.level:
            self.level = level
            self.pub.publish(Float64(data=level))


class Watcher:
    """What the watch says: its events and its /diagnostics."""

    def __init__(self, ros) -> None:
        self.node = ros.node('watcher')
        self.events: list[dict] = []
        self.diags: list = []
        self.node.create_subscription(String, f'{NS}/drift_watch/events',
                                      lambda m: self.events.append(json.loads(m.data)),
                                      QoSProfile(depth=100))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      DIAGNOSTICS_QOS)

    def _on_diag(self, msg) -> None:
        self.diags += [s for s in msg.status if s.name == f'{NS}/drift_watch']

    def kinds(self) -> list[str]:
        return [e['event'] for e in self.events]

    def event(self, kind: str) -> dict | None:
        return next((e for e in self.events if e['event'] == kind), None)


def _model() -> dict:
    from pmsm_bringup.experiments.drift_run import drive_model
    from pmsm_daq_bridge.physical import load_physical_drive

    return drive_model(load_physical_drive())


@pytest.fixture(scope='module', autouse=True)
def _warm():
    """The kernels and the model the nodes load at their start (numba's cache, the drive's
    small-signal model), loaded once for the module, before the first test's clock runs."""
    from pmsm_controller.speed_controller import SpeedController
    from pmsm_daq_bridge.physical import PhysicalPlant
    from scipy.optimize import least_squares  # noqa: F401

    from pmsm_identification import nls  # noqa: F401 - the refit's imports

    SpeedController().warm_up()
    PhysicalPlant().simulate([[1.0] * 10])
    _model()


@pytest.fixture
def loop_executor(ros):
    """An EventsExecutor on a thread of its own for the loop's nodes (the plant, the
    controller, the watch, the stepper: a lockstep loop runs several times faster there than
    in the harness's executor); the test's helpers stay on the harness."""
    import threading

    from rclpy.experimental import EventsExecutor

    ex = EventsExecutor(context=ros.context)
    stop = threading.Event()
    nodes = []

    def spin():
        while not stop.is_set() and ros.context.ok():
            ex.spin_once(timeout_sec=0.05)

    th = threading.Thread(target=spin, daemon=True)

    def add(node):
        nodes.append(node)
        ex.add_node(node)
        if not th.is_alive():
            th.start()
        return node

    yield add
    stop.set()
    th.join(5.0)
    ex.shutdown(timeout_sec=1.0)
    for n in nodes:
        n.destroy_node()


def _graph(add, clock: str, watch: dict, context):
    from pmsm_acs_tuner.drift_watch_node import DriftWatchNode
    from pmsm_controller.fstpid_controller_node import FstpidController
    from pmsm_daq_bridge.sim_plant_node import SimPlantNode

    m = _model()
    plant = add(SimPlantNode(context=context, namespace=NS, parameter_overrides=[
        Parameter('model', value='physical'), Parameter('clock', value=clock),
        Parameter('noise_std', value=0.005)]))
    ctl = add(FstpidController(context=context, namespace=NS, parameter_overrides=[
        Parameter('mode', value='pid'), Parameter('lockstep', value=clock == 'lockstep'),
        Parameter('stale_timeout', value=5.0),
        *[Parameter(k, value=v) for k, v in GAINS.items()]]))
    dw = add(DriftWatchNode(context=context, namespace=NS, parameter_overrides=[
        Parameter('model_source', value='parameters'), Parameter('model.num', value=m['num']),
        Parameter('model.den', value=m['den']), Parameter('model.delay', value=m['delay_s']),
        Parameter('watch.settle', value=0.5), Parameter('watch.calibrate', value=1.0),
        Parameter('reid.window', value=1.0),
        *[Parameter(k, value=v) for k, v in watch.items()]]))
    return plant, ctl, dw


def _set(ros, node_name: str, **values):
    from rcl_interfaces.srv import SetParameters

    me = ros.node(f'setter_{len(ros.nodes)}')
    cli = me.create_client(SetParameters, f'{NS}/{node_name}/set_parameters')
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                            for k, v in values.items()])
    res = ros.call(cli, req, timeout=10.0)
    assert res is not None and all(r.successful for r in res.results), res


def test_inertia_x3_detected_reidentified_and_proposed(ros, loop_executor):
    watcher = Watcher(ros)
    stepper = Stepper(ros, loop_executor)
    plant, _ctl, dw = _graph(loop_executor, 'lockstep', {'retune': 'propose'},
                             ros.context)
    # calibrated on the nominal drive, then its load inertia x3 while it runs
    assert ros.spin_until(lambda: dw.watch is not None and dw.watch.calibrated
                          and stepper.samples > 1000, 30.0), (dw.state, stepper.samples)
    assert not dw.watch.alarm[0] and 'drift_detected' not in watcher.kinds()
    # the change halfway between two flips of the reference (the speed settled, where an
    # inertia changes nothing until the next flip), set while the lockstep plant is paused
    # there. Set while it ran, it landed wherever the loop was when the set came in: inside
    # a flip's transient the CUSUM, already part charged, could trip within a few samples,
    # on a residual since the onset of 2.9-3.0 sigma (under the 3 below), else at the next
    # flip on 11-13 sigma
    flip = math.floor((plant.k * plant.ts - 0.25) / 0.5) + 1
    _set(ros, 'sim_plant', pause_at=0.25 + 0.5 * flip + 0.25)
    assert ros.spin_until(lambda: plant.paused, 30.0)
    k_before = plant.k
    _set(ros, 'sim_plant', load_inertia_scale=3.0)
    k_after = plant.k
    _set(ros, 'sim_plant', pause_at=-1.0, paused=False)
    assert ros.spin_until(lambda: watcher.event('proposal') is not None, 30.0), (
        watcher.kinds(), dw.state, dw.note, dw.watch.sigma, dw.watch.mu, dw.watch.sd)
    det = watcher.event('drift_detected')
    # in the loop's clock (the samples' stamps): after the change, within 1 s of it
    assert k_before * plant.ts < det['alarm_stamp'] <= k_after * plant.ts + 1.0, (
        det, k_before, k_after)
    reid = watcher.event('reidentified')
    assert reid['fit_percent'] > 80.0
    from pmsm_bringup.experiments.drift_run import static_gain
    from pmsm_daq_bridge.physical import load_physical_drive, small_signal_zpk
    from pmsm_identification.drift import dominant_pole

    z = small_signal_zpk(load_physical_drive().with_(j_load=3e-3))
    g, p = static_gain(z) * DRIVE.speed_per_volt, dominant_pole(z.poles)
    assert abs(reid['static_gain'] / g - 1.0) < 0.10
    assert abs(complex(*reid['dominant_pole']) - p) / abs(p) < 0.10
    prop = watcher.event('proposal')['parameters']
    assert prop['model.den'] == reid['den']
    # /diagnostics: WARN with the residual and the estimated change
    assert ros.spin_until(lambda: any(level_of(s.level) == WARN and 'change.residual_rms'
                                      in diagnostic_values(s) for s in watcher.diags), 5.0)
    st = next(s for s in watcher.diags if 'change.residual_rms' in diagnostic_values(s))
    v = diagnostic_values(st)
    assert float(v['change.residual_rms']) > 3.0 and 'residual' in v and 'cusum' in v


class StandInTuner:
    """The tuner's parameter and ~/tune interface: model.* and verify.enabled, and a tune
    that answers with a verification verdict (what acs_tuner answers)."""

    def __init__(self, ros) -> None:
        from rclpy.node import Node

        self.node = ros.add(Node('acs_tuner', namespace=NS, context=ros.context))
        for name, v in (('model.num', [0.0]), ('model.den', [0.0]), ('model.delay', -1.0),
                        ('model.ts', 0.0), ('verify.enabled', False),
                        ('cost.min_phase_margin_deg', 45.0)):
            self.node.declare_parameter(name, v)
        for name in ('model.frf.w', 'model.frf.re', 'model.frf.im', 'model.frf.coherence',
                     'model.band', 'model.error_bound'):
            self.node.declare_parameter(name, [1.0])
        self.sets: list[list[str]] = []
        self.node.add_on_set_parameters_callback(self._on_set)
        self.node.create_service(Trigger, '~/tune', self._on_tune)
        self.tunes = 0

    def _on_set(self, params):
        self.sets.append([p.name for p in params])
        return SetParametersResult(successful=True)

    def _on_tune(self, request, response):
        self.tunes += 1
        p = self.node.get_parameter
        assert p('verify.enabled').value
        response.success = True
        response.message = json.dumps({
            'applied': True, 'gains': {'kp': 0.002, 'ki': 0.4, 'kd': 0.0},
            'verification': {'verdict': 'verified', 'reason': 'the step passed'},
            'margins': {'gain_margin_db': 9.0, 'phase_margin_deg': 60.0},
            'model_den': list(p('model.den').value)})
        return response


def test_apply_sets_the_model_and_tunes_with_verification(ros, loop_executor):
    watcher = Watcher(ros)
    stepper = Stepper(ros, loop_executor)
    tuner = StandInTuner(ros)
    plant, _ctl, dw = _graph(loop_executor, 'lockstep', {'retune': 'apply'},
                             ros.context)
    assert ros.spin_until(lambda: dw.watch is not None and dw.watch.calibrated
                          and stepper.samples > 1000, 30.0)
    _set(ros, 'sim_plant', load_inertia_scale=3.0)
    assert ros.spin_until(lambda: watcher.event('retune') is not None, 30.0), watcher.kinds()
    ret = watcher.event('retune')
    assert ret['applied'] and ret['verdict'] == 'verified'
    assert tuner.tunes == 1
    # one atomic set: the model, its period, no stale measurement, verification on
    assert len(tuner.sets) == 1 and {'model.num', 'model.den', 'model.delay', 'verify.enabled',
                                     'model.frf.w', 'model.ts'} <= set(tuner.sets[0])
    assert list(tuner.node.get_parameter('model.den').value) == \
        watcher.event('reidentified')['den']
    assert list(tuner.node.get_parameter('model.frf.w').value) == [0.0]
    assert tuner.node.get_parameter('cost.min_phase_margin_deg').value == 55.0
    kinds = watcher.kinds()
    assert kinds.index('drift_detected') < kinds.index('reidentified') < \
        kinds.index('retune_requested') < kinds.index('retune')
    assert ros.spin_until(lambda: any('retune.verdict' in diagnostic_values(s)
                                      for s in watcher.diags), 5.0)


@pytest.mark.parametrize('fault', ['torque_limit', 'stall'])
def test_a_change_it_cannot_handle_is_an_error_and_0_v(ros, loop_executor, fault):
    """The drive held at its torque limit (here a limit below the torque the operating point
    needs), or a stalled motor (a reference of 0 under a command the controller keeps up):
    ERROR, the controller's mode off, 0 V from the plant's command watchdog, no retune."""
    watcher = Watcher(ros)
    tuner = StandInTuner(ros)
    watch = ({'fault.torque_limit': 1.0} if fault == 'torque_limit' else
             {'fault.stall_speed': 1e3, 'fault.stall_command': 0.1, 'fault.stall_time': 0.3})
    plant, ctl, dw = _graph(loop_executor, 'wall', {'retune': 'apply', **watch},
                            ros.context)
    pub = ros.node('ref', namespace=NS).create_publisher(Float64, 'speed_reference', 10)
    pub.publish(Float64(data=R0))
    assert ros.spin_until(lambda: watcher.event('safe_state') is not None, 20.0), (
        watcher.kinds(), dw.state)
    assert watcher.event('fault') and 'retune' not in watcher.kinds() and tuner.tunes == 0
    word = 'torque limit' if fault == 'torque_limit' else 'stalled'
    assert word in watcher.event('fault')['reason']
    assert watcher.event('safe_state')['mode_off']
    assert ctl.get_parameter('mode').value == 'off'
    assert ros.spin_until(lambda: plant.applied == 0.0 and plant.guard.stale, 5.0)
    assert ros.spin_until(lambda: any(level_of(s.level) == ERROR for s in watcher.diags), 5.0)
    # it stays an ERROR (no retune) until rearmed
    me = ros.node('rearm')
    res = ros.call(me.create_client(Trigger, f'{NS}/drift_watch/rearm'), Trigger.Request())
    assert res is not None and res.success and dw.state != 'fault'


def test_the_model_comes_from_the_tuner_or_a_new_identification(ros):
    """model_source tuner: the tuner's model.* read at start; a new identification's
    ~/result (transient local) replaces it."""
    from pmsm_acs_tuner.drift_watch_node import DriftWatchNode

    watcher = Watcher(ros)
    tuner = StandInTuner(ros)
    m = _model()
    tuner.node.set_parameters([Parameter('model.num', value=m['num']),
                               Parameter('model.den', value=m['den']),
                               Parameter('model.delay', value=0.002)])
    dw = ros.add(DriftWatchNode(context=ros.context, namespace=NS))
    assert ros.spin_until(lambda: watcher.event('model') is not None, 15.0), watcher.kinds()
    ev = watcher.event('model')
    assert ev['source'] == 'tuner' and ev['den'] == m['den'] and ev['delay_s'] == 0.002
    pub = ros.node('ident', namespace=NS).create_publisher(
        String, 'identification/result',
        QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    summ = {'best': 'p2', 'ts': DRIVE.ts, 'models': [
        {'name': 'p2', 'num': [600000.0], 'den': [1.0, 90.0, 20000.0], 'delay_s': 0.001}]}
    pub.publish(String(data=json.dumps(summ)))
    assert ros.spin_until(lambda: any(e['event'] == 'model' and e['source'] ==
                                      'identification' for e in watcher.events), 10.0)
    assert dw.model['den'] == [1.0, 90.0, 20000.0] and dw.model['delay_s'] == 0.001
