"""The acs_tuner node in-process: ~/tune against a running controller node."""

from __future__ import annotations

import json
import threading

import pytest

rclpy = pytest.importorskip('rclpy')

from pmsm_acs_tuner.acs_tuner_node import AcsTunerNode  # noqa: E402
from pmsm_common.drive import DRIVE  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue, SetParametersResult  # noqa: E402,I001
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

NUM, DEN = DRIVE.model_rad()      # Table 1 [rad/s per V]

FAST = {'loop.horizon': 0.3, 'acs.ants': 8, 'acs.iterations': 4}
# FSTOPID: with seed 0 no candidate of so short a search passes (the tune is refused)
FAST_FSTPID = {**FAST, 'target': 'fstpid', 'acs.seed': 1}


GAINS = ('kp', 'ki', 'kd', 'ke', 'kde', 'kp1_scale', 'ki1_scale', 'kd1_scale')
LAW = {'u_min': DRIVE.u_min, 'u_max': DRIVE.u_max, 'd_filter_tau': 0.002,
       'derivative_on': 'measurement', 'anti_windup': 'back_calculation', 'tracking_tau': 0.02,
       'rate_hz': DRIVE.rate_hz, 'setpoint_weight': 1.0, 'd_setpoint_weight': 0.0,
       'i_deadband': 0.0, 'i_min': -(DRIVE.u_max - DRIVE.u_min),
       'i_max': DRIVE.u_max - DRIVE.u_min, 'rules_file': ''}


class FakeController(Node):
    """Declares kp, ki, kd, ke, kde and the law settings (unless ``law`` is None); refuses
    negative gains (or everything); records each set."""

    def __init__(self, context, refuse_all: bool = False, name: str = 'fstpid_controller',
                 law: dict | None = LAW):
        super().__init__(name, context=context)
        self.refuse_all = False
        self.calls: list[list[str]] = []
        self.add_on_set_parameters_callback(self._on_set)
        for n, v in (('kp', 0.01), ('ki', 0.1), ('kd', 0.0), ('ke', 0.0159), ('kde', 0.001),
                     ('kp1_scale', 1.0), ('ki1_scale', 1.0), ('kd1_scale', 1.0),
                     *(law or {}).items()):
            self.declare_parameter(n, v)
        self.calls.clear()
        self.refuse_all = refuse_all

    def _on_set(self, params):
        self.calls.append(sorted(p.name for p in params))
        if self.refuse_all:
            return SetParametersResult(successful=False, reason='refused for the test')
        for p in params:
            if isinstance(p.value, float) and p.value < 0 and p.name in GAINS:
                return SetParametersResult(successful=False, reason=f'{p.name} negative')
        return SetParametersResult(successful=True)

    def gains(self, names=('kp', 'ki', 'kd')):
        return {n: self.get_parameter(n).value for n in names}


def _overrides(d: dict):
    from rclpy.parameter import Parameter as P
    return [P(k, value=v) for k, v in d.items()]


@pytest.fixture
def tuner_factory(ros):
    """Start AcsTunerNode on its own multi-threaded executor (the tune blocks its callback)."""
    started = []

    def make(**params):
        # the tune alone: the verification on a plant has tests of its own
        # (test_verify_node.py)
        params = {'verify.enabled': False, **params}
        node = AcsTunerNode(context=ros.context, parameter_overrides=_overrides(params))
        ex = MultiThreadedExecutor(num_threads=3, context=ros.context)
        ex.add_node(node)
        stop = threading.Event()

        def spin():
            while not stop.is_set() and ros.context.ok():
                ex.spin_once(timeout_sec=0.05)

        th = threading.Thread(target=spin, daemon=True)
        th.start()
        started.append((node, ex, stop, th))
        return node

    yield make
    for node, ex, stop, th in started:
        stop.set()
        th.join(5.0)
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()


def _tune(ros, client_node, timeout=60.0):
    cli = client_node.create_client(Trigger, '/acs_tuner/tune')
    res = ros.call(cli, Trigger.Request(), timeout=timeout)
    assert res is not None, 'no answer from ~/tune'
    return res.success, json.loads(res.message)


def test_tune_sets_gains_atomically_and_publishes_progress(ros, tuner_factory):
    ctrl = ros.add(FakeController(ros.context))
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **FAST})
    me = ros.node('tester')
    progress = []
    me.create_subscription(String, '/acs_tuner/progress',
                           lambda m: progress.append(json.loads(m.data)), 10)
    ok, out = _tune(ros, me)
    assert ok, out
    assert out['applied'] and out['evaluations'] == 8 * 4 + 0
    assert set(out['gains']) == {'kp', 'ki', 'kd', 'setpoint_weight'}
    assert ctrl.calls == [['kd', 'ki', 'kp', 'setpoint_weight']]     # one atomic call
    for k, v in ctrl.gains(('kp', 'ki', 'kd', 'setpoint_weight')).items():
        assert v == pytest.approx(out['gains'][k], rel=0, abs=0)
    assert set(out['metrics']) >= {'rise_time', 'overshoot_percent', 'settling_time',
                                   'steady_state_error', 'iae'}
    assert ros.spin_until(lambda: len(progress) == 4, 5.0)
    assert [p['iteration'] for p in progress] == [1, 2, 3, 4]
    assert progress[-1]['best_cost'] == pytest.approx(out['cost'])


def test_fstpid_target_sets_fuzzy_gains_too(ros, tuner_factory, tmp_path, monkeypatch):
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))
    ctrl = ros.add(FakeController(ros.context))
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **FAST_FSTPID})
    ok, out = _tune(ros, ros.node('tester'))
    assert ok, out
    assert ctrl.calls == [sorted([*GAINS, 'setpoint_weight'])]
    fuzzy = ('ke', 'kde', 'kp1_scale', 'ki1_scale', 'kd1_scale', 'setpoint_weight')
    assert ctrl.gains(fuzzy) == {k: out['gains'][k] for k in fuzzy}
    # the applied gains are recorded as the last tune (pmsm experiment's default)
    rec = json.loads((tmp_path / 'ros_home' / 'pmsm' / 'last_tune.json').read_text())
    assert rec['gains'] == out['gains'] and rec['target'] == 'fstpid'
    assert rec['source'].startswith('acs_tuner node') and rec['model']['den'] == DEN


def test_refusing_controller_leaves_gains_unchanged(ros, tuner_factory):
    ctrl = ros.add(FakeController(ros.context, refuse_all=True))
    before = ctrl.gains()
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **FAST})
    ok, out = _tune(ros, ros.node('tester'))
    assert not ok and not out['applied']
    assert 'refused' in out['reason']
    assert ctrl.gains() == before and len(ctrl.calls) == 1


def test_unreachable_controller(ros, tuner_factory):
    # Its law settings cannot be read: no tune at all.
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, 'controller_node': 'nobody',
                     'controller_timeout': 0.5, **FAST})
    ok, out = _tune(ros, ros.node('tester'))
    assert not ok and 'unreachable' in out['reason'] and 'cannot read' in out['reason']
    assert 'gains' not in out and not out['applied']


def test_unreachable_controller_with_own_loop_settings(ros, tuner_factory):
    # loop.from_controller false: the tune runs on loop.*, then the gains cannot be set.
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, 'controller_node': 'nobody',
                     'controller_timeout': 0.5, 'loop.from_controller': False, **FAST})
    ok, out = _tune(ros, ros.node('tester'))
    assert not ok and 'unreachable' in out['reason'] and out['gains']
    assert out['loop_source'] == 'parameters'


def test_controller_without_law_settings_refused_or_own_settings_used(ros, tuner_factory):
    ctrl = ros.add(FakeController(ros.context, law=None))
    before = ctrl.gains()
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **FAST})
    me = ros.node('tester')
    ok, out = _tune(ros, me)
    assert not ok and 'cannot read' in out['reason'] and 'rate_hz' in out['reason']
    assert not ctrl.calls
    cli = me.create_client(SetParameters, '/acs_tuner/set_parameters')
    req = SetParameters.Request(parameters=[Parameter(
        name='loop.from_controller',
        value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=False))])
    res = ros.call(cli, req)
    assert res is not None and res.results[0].successful
    # b is tuned by default, and this controller has no setpoint weight: refused, as a whole
    ok, out = _tune(ros, me)
    assert not ok and not out['applied'] and 'refused' in out['reason'], out
    assert 'setpoint_weight' in out['gains'] and ctrl.gains() == before
    req = SetParameters.Request(parameters=[Parameter(
        name='loop.tune_setpoint_weight',
        value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value='false'))])
    res = ros.call(cli, req)
    assert res is not None and res.results[0].successful
    ok, out = _tune(ros, me)
    assert ok, out
    assert out['loop_source'] == 'parameters' and ctrl.calls[-1] == ['kd', 'ki', 'kp']


def test_mistyped_law_setting_refused(ros, tuner_factory):
    ctrl = ros.add(FakeController(ros.context, law={**LAW, 'rate_hz': 'fast'}))
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **FAST})
    ok, out = _tune(ros, ros.node('tester'))
    assert not ok and 'rate_hz' in out['reason'] and not ctrl.calls


@pytest.mark.parametrize('params, why', [
    ({}, 'no model'),
    ({'model.num': [1.0], 'model.den': [1.0, -3.0]}, 'not stable'),
    ({'model.num': [-5.0], 'model.den': [1.0, 3.0]}, 'positive'),
    ({'model.num': [1.0, 0.0], 'model.den': [1.0, 3.0]}, 'strictly proper'),
])
def test_bad_model_refused_with_reason(ros, tuner_factory, params, why):
    ctrl = ros.add(FakeController(ros.context))
    tuner_factory(**params, **FAST)
    ok, out = _tune(ros, ros.node('tester'))
    assert not ok and why in out['reason'] and not ctrl.calls


def test_nonsense_parameters_refused_on_set(ros, tuner_factory):
    tuner_factory(**{'model.num': NUM, 'model.den': DEN})
    me = ros.node('tester')
    cli = me.create_client(SetParameters, '/acs_tuner/set_parameters')
    for name, value in (('acs.ants', ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                     integer_value=0)),
                        ('acs.q0', ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                   double_value=2.0)),
                        ('cost.kind', ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                      string_value='fastest')),
                        ('target', ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                   string_value='lqr'))):
        req = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
        res = ros.call(cli, req)
        assert res is not None and not res.results[0].successful, name
        assert res.results[0].reason


def test_busy_while_running_and_other_callbacks_served(ros, tuner_factory):
    ctrl = ros.add(FakeController(ros.context))
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, 'loop.horizon': 1.0,
                     'acs.ants': 20, 'acs.iterations': 400})
    me = ros.node('tester')
    progress = []
    me.create_subscription(String, '/acs_tuner/progress', lambda m: progress.append(m), 10)
    cli = me.create_client(Trigger, '/acs_tuner/tune')
    assert cli.wait_for_service(timeout_sec=5.0)
    first = cli.call_async(Trigger.Request())
    assert ros.spin_until(lambda: len(progress) >= 1, 30.0), 'tune did not start'
    # While it runs: a second tune is answered busy, parameters are served.
    second = ros.call(cli, Trigger.Request(), timeout=5.0)
    assert second is not None and not second.success
    assert 'busy' in json.loads(second.message)['reason']
    gp = me.create_client(GetParameters, '/acs_tuner/get_parameters')
    got = ros.call(gp, GetParameters.Request(names=['acs.ants']), timeout=5.0)
    assert got is not None and got.values[0].integer_value == 20
    assert not first.done()
    assert ros.spin_until(first.done, 120.0)
    assert first.result().success and ctrl.calls == [['kd', 'ki', 'kp', 'setpoint_weight']]


def test_against_the_real_controller_node(ros, tuner_factory):
    mod = pytest.importorskip('pmsm_controller.fstpid_controller_node')
    cls = next((c for c in vars(mod).values() if isinstance(c, type) and issubclass(c, Node)
                and c.__module__ == mod.__name__), None)
    if cls is None:
        pytest.skip('no controller node class')
    ctrl = ros.add(cls(context=ros.context))
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **FAST})
    ok, out = _tune(ros, ros.node('tester'))
    assert ok, out
    for k in ('kp', 'ki', 'kd'):
        assert ctrl.get_parameter(k).value == out['gains'][k]


def test_fstpid_target_against_the_real_controller_node(ros, tuner_factory):
    mod = pytest.importorskip('pmsm_controller.fstpid_controller_node')
    cls = next((c for c in vars(mod).values() if isinstance(c, type) and issubclass(c, Node)
                and c.__module__ == mod.__name__), None)
    if cls is None:
        pytest.skip('no controller node class')
    ctrl = ros.add(cls(context=ros.context))
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **FAST_FSTPID})
    ok, out = _tune(ros, ros.node('tester'))
    assert ok, out
    for k in ('kp', 'ki', 'kd', 'ke', 'kde'):
        assert ctrl.get_parameter(k).value == out['gains'][k]


def test_tunes_the_loop_the_real_controller_runs(ros, tuner_factory):
    """The controller's limits, filter, anti-windup, rate and fuzzy gains are the loop the
    tuner scores: the gains equal an offline tune on exactly that loop, not on loop.*."""
    from pmsm_acs_tuner.tuner import tuner_from_parameters
    from pmsm_controller.fstpid_controller_node import FstpidController
    from rclpy.parameter import Parameter as P

    law = {'u_min': 0.5, 'u_max': 4.0, 'd_filter_tau': 0.005, 'derivative_on': 'error',
           'anti_windup': 'conditional_integration', 'tracking_tau': 0.05, 'rate_hz': 500.0,
           'ke': 0.02, 'kde': 0.002}
    ctrl = ros.add(FstpidController(context=ros.context,
                                    parameter_overrides=[P(k, value=v) for k, v in law.items()]))
    # The tuner's own loop.* differ everywhere; they must not be used.
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **FAST_FSTPID,
                     'loop.u_max': 5.0, 'loop.ts': 0.001, 'loop.anti_windup': 'none'})
    ok, out = _tune(ros, ros.node('tester'))
    assert ok, out
    assert out['loop_source'] == 'controller'
    used = out['loop']
    assert used['ts'] == 1.0 / 500.0 and used['u_min'] == 0.5 and used['u_max'] == 4.0
    assert used['d_filter_tau'] == 0.005 and used['tracking_tau'] == 0.05
    assert used['derivative_on'] == 'error' and used['anti_windup'] == 'conditional_integration'
    assert used['ke'] == 0.02 and used['kde'] == 0.002
    offline = tuner_from_parameters({
        'model.num': NUM, 'model.den': DEN, **FAST_FSTPID,
        **{f'loop.{k}': v for k, v in law.items() if k != 'rate_hz'},
        'loop.ts': 1.0 / 500.0}).tune()
    assert out['gains'] == offline.gains and out['cost'] == offline.cost
    # every tuned gain, the fuzzy output scaling included, is what the controller now has
    assert {'kp1_scale', 'ki1_scale', 'kd1_scale'} <= set(out['gains'])
    for k, v in out['gains'].items():
        assert ctrl.get_parameter(k).value == v


def test_the_tuner_reads_every_law_setting_of_the_controller():
    """One law: every controller setting that shapes the law is read into the tuner's loop,
    and the tuner's own loop.* defaults are the controller's defaults."""
    from dataclasses import fields

    from pmsm_acs_tuner.acs_tuner_node import LAW_SETTINGS
    from pmsm_acs_tuner.closed_loop import LoopSpec
    from pmsm_controller.speed_controller import SETTINGS

    from pmsm_controller import controllers

    not_law = {'mode', 'stale_timeout', 'max_dt', 'reset_keeps_integral', *controllers.GAINS}
    assert {p.name for p in SETTINGS} - not_law == set(LAW_SETTINGS) - {'ke', 'kde'}
    spec = {f.name: f.default for f in fields(LoopSpec)}
    for p in SETTINGS:
        target = LAW_SETTINGS.get(p.name, (None,))[0]
        if target and p.name != 'rate_hz':
            assert spec[target.removeprefix('loop.')] == p.default, p.name


def test_config_target_is_a_registered_controller_type():
    from pathlib import Path

    import yaml

    from pmsm_controller import controllers

    cfg = Path(__file__).resolve().parents[2] / 'pmsm_bringup' / 'config' / 'acs_tuner.yaml'
    doc = yaml.safe_load(cfg.read_text())['/**/acs_tuner']['ros__parameters']
    assert doc['target'] in controllers.names()


USB_LOOP = {'loop.from_controller': False, 'loop.ts': 0.01, 'loop.io_delay': 0.002}


def test_tune_answers_the_margins_at_the_loop_rate_and_delay(ros, tuner_factory):
    ros.add(FakeController(ros.context))
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **USB_LOOP})
    ok, out = _tune(ros, ros.node('tester'))
    assert ok, out
    m = out['margins']
    assert m['rate_hz'] == pytest.approx(100.0) and m['io_delay'] == 0.002
    assert m['stable'] and m['max_pole_magnitude'] < 1.0
    assert m['gain_margin_db'] > 0 and m['phase_margin_deg'] > 0 and m['modulus_margin'] > 0
    assert out['loop']['io_delay'] == 0.002


def test_unstable_gains_are_refused_and_not_applied(ros, tuner_factory, tmp_path, monkeypatch):
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))
    ctrl = ros.add(FakeController(ros.context))
    # the 1 kHz box (scales 1) on the 100 Hz loop with 2 ms of delay, the graph ants alone (no
    # archive, no restart): every candidate's loop is unstable there, no candidate passes, the
    # tune is refused with the figures (333 evaluations for each of Kp, Ki, Kd and b: 67 of 20
    # ants)
    tuner_factory(**{'model.num': NUM, 'model.den': DEN, **USB_LOOP,
                     'encoding.scales': [1.0, 1.0, 1.0], 'acs.seed': 1, 'acs.archive': 0,
                     'acs.restart': 0, 'cost.min_gain_margin_db': 0.0,
                     'cost.min_phase_margin_deg': 0.0, 'cost.min_modulus_margin': 0.0})
    before = ctrl.gains()
    ok, out = _tune(ros, ros.node('tester'))
    assert not ok and not out['applied'] and 'gains' not in out
    assert 'no candidate passed in 1340 evaluations at 100 Hz with 2 ms I/O delay' in \
        out['reason']
    assert '\n' not in out['reason']
    assert out['evaluations'] == 1340 and sum(out['failures'].values()) == 1340
    assert out['most'] == 'unstable'
    assert ctrl.calls == [] and ctrl.gains() == before
    assert not (tmp_path / 'ros_home' / 'pmsm' / 'last_tune.json').exists()


def test_the_node_follows_the_drive_profile(tmp_path):
    """Started with PMSM_PROFILE=usb6008, the node's loop is the profile's rate and delay."""
    import os
    import subprocess
    import sys

    code = '''if True:
        import json
        import rclpy
        from rclpy.context import Context
        from pmsm_acs_tuner.acs_tuner_node import AcsTunerNode
        ctx = Context()
        rclpy.init(context=ctx)
        node = AcsTunerNode(context=ctx)
        print(json.dumps({n: node.get_parameter(n).value
                          for n in ('loop.ts', 'loop.io_delay', 'loop.u_max')}))
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    '''
    from pmsm_common.drive import load_profile

    for name in ('usb6008', 'fast_daq'):
        p = load_profile(name)
        env = {**os.environ, 'PMSM_PROFILE': name, 'ROS_HOME': str(tmp_path)}
        r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                           env=env, timeout=120)
        assert r.returncode == 0, r.stderr
        got = json.loads(r.stdout.strip().splitlines()[-1])
        assert got == {'loop.ts': p.ts, 'loop.io_delay': p.timing.io_delay_s,
                       'loop.u_max': p.u_max}
