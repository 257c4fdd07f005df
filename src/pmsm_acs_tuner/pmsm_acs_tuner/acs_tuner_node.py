"""Node ``acs_tuner``: ACS-tune the controller's gains on the current model, on request.

Service ``~/tune`` (std_srvs/Trigger): builds a :class:`pmsm_acs_tuner.tuner.Tuner` from the
parameters (model.*, loop.*, cost.*, acs.*, encoding.*, target), runs it, then sets the gains
on the controller node (parameter ``controller_node``) with ONE call of its standard
``set_parameters_atomically`` service: kp, ki, kd (and ke, kde for ``target: fstpid``). The
response: ``success`` and, in ``message``, a JSON object::

    {"gains": {"kp", "ki", "kd"[, "ke", "kde"]}, "cost", "metrics": {...}, "j1",
     "margins": {...}, "evaluations", "iterations", "seconds", "applied": bool,
     "controller": name, "reason": text, "loop": {...},
     "loop_source": "controller" | "parameters"}

``margins``: the discrete margins of the gains at the loop's rate and I/O delay
(``gain_margin_db``, ``phase_margin_deg``, ``modulus_margin``, ``max_pole_magnitude``,
``stable``, ...; :meth:`pmsm_acs_tuner.tuner.Tuner.margins`). The loop's period and I/O delay
default to the drive profile's (``loop.ts``, ``loop.io_delay`` from
:data:`pmsm_common.drive.DRIVE`, i.e. ``$PMSM_PROFILE``); the controller's ``rate_hz`` replaces
``loop.ts`` when the loop is read from it. Gains that are unstable there are never applied,
nor the best of a search in which no candidate passed (stable, margins met, settled): the
tune answers ``success: false`` with the reason (:class:`pmsm_acs_tuner.tuner.TuneError`),
``"applied": false`` and the figures (``evaluations``, ``failures`` per reason, ``most``,
``best_cost``, ``best_gains``); the controller keeps its gains and nothing is recorded as
the last tune.

The loop that really runs: before a tune (``loop.from_controller: true``, the default) the
node reads the controller node's law settings through its standard ``get_parameters``
service and scores the candidates on exactly that loop::

    controller parameter    ->  closed-loop model
    u_min, u_max            ->  loop.u_min, loop.u_max        [V]
    d_filter_tau            ->  loop.d_filter_tau             [s]
    derivative_on           ->  loop.derivative_on
    anti_windup             ->  loop.anti_windup
    tracking_tau            ->  loop.tracking_tau             [s]
    rate_hz                 ->  loop.ts = 1 / rate_hz         [s]
    ke, kde                 ->  loop.ke, loop.kde             (fuzzy gains when not tuned)
    setpoint_weight         ->  loop.setpoint_weight          (b)
    d_setpoint_weight       ->  loop.d_setpoint_weight        (c)
    i_deadband              ->  loop.i_deadband               [rad/s]
    i_min, i_max            ->  loop.i_min, loop.i_max        [V]
    rules_file              ->  the fuzzy rule base ('' = packaged default)

If they cannot be read (no service, no
answer, a setting missing or of the wrong type, a rules file that does not load) the tune
fails with the reason and no gain changes. With ``loop.from_controller: false`` the node's own
``loop.*`` parameters are used instead. The settings used are in the response
(``"loop"``, ``"loop_source"``).

``success`` is true only when the tune ran AND the controller accepted the gains. Bad input
(no model, an unstable or non-physical model, bad settings) -> success false and the reason;
a second request while a tune runs -> success false, ``busy``; the controller unreachable or
refusing -> success false, and no gain was changed (the call is atomic).

Progress: after each ACS iteration, ``~/progress`` (std_msgs/String) carries a JSON object
``{"iteration", "iterations", "best_cost", "iteration_best", "iteration_median",
"evaluations", "seconds"}``, and the same is logged (throttled to one line per second).

The optimization runs inside the service callback, which is in its own reentrant callback
group; the executor is multi-threaded, so the node's other callbacks (parameter services,
the controller client's response, a second ``~/tune`` answered busy) keep being served.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import asdict

from pmsm_common.drive import DRIVE
from pmsm_common.params import Param, ParamSet
from pmsm_common.ros_diagnostics import OK, WARN, Diagnostics
from pmsm_common.ros_runtime import ResentCall, declare_parameters, executor_param, run_node
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import (
    GetParameters,
    ListParameters,
    SetParameters,
    SetParametersAtomically,
)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import QoSProfile
from std_msgs.msg import String
from std_srvs.srv import Trigger

from pmsm_controller import controllers

from .commission import verify_gains
from .ros_step_runner import StepRunner
from .tuner import (
    TARGETS,
    TuneError,
    Tuner,
    json_safe,
    parameter_defaults,
    specs_from_parameters,
    tuner_from_parameters,
)
from .verify import VerifySpec

__all__ = ['AcsTunerNode', 'PARAMS', 'main']

# Controller parameter -> (tuner loop parameter, expected Python type).
LAW_SETTINGS = {
    'u_min': ('loop.u_min', float),
    'u_max': ('loop.u_max', float),
    'd_filter_tau': ('loop.d_filter_tau', float),
    'derivative_on': ('loop.derivative_on', str),
    'anti_windup': ('loop.anti_windup', str),
    'tracking_tau': ('loop.tracking_tau', float),
    'rate_hz': ('loop.ts', float),
    'ke': ('loop.ke', float),
    'kde': ('loop.kde', float),
    'setpoint_weight': ('loop.setpoint_weight', float),
    'd_setpoint_weight': ('loop.d_setpoint_weight', float),
    'i_deadband': ('loop.i_deadband', float),
    'i_min': ('loop.i_min', float),
    'i_max': ('loop.i_max', float),
    'rules_file': (None, str),
}


_HELP = {
    'model.delay': "the model's own input delay [s] as identified (command topic to speed "
                   'topic, the I/O delay included); < 0: none, loop.io_delay applies',
    'model.ts': 'sample period [s] of the identified model and its measured frequency '
                'response (0: none)',
    'model.frf.w': 'measured frequency response: frequencies [rad/s] ([0.0]: none)',
    'model.frf.re': 'measured frequency response: real part [rad/s per V]',
    'model.frf.im': 'measured frequency response: imaginary part [rad/s per V]',
    'model.frf.coherence': 'measured frequency response: coherence',
    'model.band': 'band [w_lo, w_hi] [rad/s] where the model is trusted',
    'model.error_bound': "the model's multiplicative error bound at each model.frf.w",
    'cost.min_modulus_margin': 'required modulus margin min |1 + L| (0.5: sensitivity peak '
                               '<= 6 dB; 0: none)',
    'cost.crossover_room': 'with a measurement: gain crossover below the band top / this',
    'loop.ts': 'controller period Ts [s] (default the drive profile\'s)',
    'loop.io_delay': 'I/O delay from the speed sample to the command at the drive [s] '
                     '(default the drive profile\'s timing.io_delay_s)',
    'loop.horizon': 'simulated step horizon [s]',
    'loop.reference': 'reference step [rad/s] (20 pi = 2 V of speed signal)',
    'loop.u_min': 'command lower limit [V]',
    'loop.u_max': 'command upper limit [V]',
    'loop.d_filter_tau': 'derivative filter time constant of the law [s]',
    'loop.tracking_tau': 'back-calculation tracking time constant [s]',
    'loop.anti_windup': 'back_calculation | conditional_integration | none',
    'loop.derivative_on': 'measurement | error',
    'loop.ke': 'fuzzy error normalizing gain when not tuned [s/rad]',
    'loop.kde': 'fuzzy error-rate normalizing gain when not tuned [s^2/rad]',
    'loop.setpoint_weight': 'setpoint weight b of the proportional term',
    'loop.tune_setpoint_weight': "b tuned with the gains (a 2-DOF PID): 'true', 'false', or "
                                 "'auto' (tuned where the loop has the load at the command, "
                                 'loop.volts_per_newton_metre > 0)',
    'loop.d_setpoint_weight': 'setpoint weight c of the derivative (on the measurement)',
    'loop.i_deadband': 'integration dead-band of the law [rad/s]',
    'loop.i_min': 'integral-term clamp, low [V] (-.inf: none)',
    'loop.i_max': 'integral-term clamp, high [V] (.inf: none)',
    'loop.load_time': 'load torque step instant [s] (< 0: none)',
    'loop.load_torque': 'load torque after the step [N m]',
    'loop.volts_per_newton_metre': 'load torque referred to the drive input [V/(N m)]',
    'loop.band': 'settling band, fraction of the step',
    'cost.kind': 'j1 | iae | ise | itae',
    'cost.c1': 'J1 weight of the rise time [1/s]',
    'cost.c2': 'J1 weight of the overshoot [1/%]',
    'cost.c3': 'J1 weight of the settling time [1/s]',
    'cost.c4': 'J1 weight of the steady-state error [1/%]',
    'cost.t_rd': 'desired rise time [s]',
    'cost.m_pd': 'desired overshoot [%]',
    'cost.t_sd': 'desired settling time [s]',
    'cost.e_ssd': 'desired steady-state error [% of the step]',
    'cost.c7': 'weight of the delay time (to half the step) [1/s]',
    'cost.t_dd': 'desired delay time [s]',
    'cost.c_tie': 'weight of the normalized IAE tie-break [1/s]',
    'cost.worst': 'cost of an unstable or unsettled candidate',
    'cost.hold': 'fraction of the horizon the response must end inside the band',
    'cost.c5': 'weight of the peak deviation after a load step [1/%]',
    'cost.d_pd': 'desired peak deviation after a load step [% of the reference]',
    'cost.c6': 'weight of the recovery time after a load step [1/s]',
    'cost.t_recd': 'desired recovery time after a load step [s]',
    'cost.min_gain_margin_db': 'required gain margin at the loop rate and delay [dB] (0: none)',
    'cost.min_phase_margin_deg': 'required phase margin [deg] (0: none)',
    'scenarios.set': "scenarios a candidate is scored on: paper (Tests 1-3) | paper_full | a "
                     "YAML file | none (the single step of loop.*); NAME+uncertainty adds "
                     "each scenario on the plant with 20 % less and more gain",
    'scenarios.combine': 'sum (weighted mean) | worst (largest weighted cost)',
    'scenarios.held_out': 'scored after the tune: default | none | a YAML file',
    'seed.from_pid': 'a fuzzy target starts from the best PID of the same settings (tuned '
                     'first; output scales 0: the PID exactly), so it is never worse',
    'acs.ants': 'colony size',
    'acs.iterations': 'iterations (0: from acs.evaluations_per_gain)',
    'acs.q0': 'exploitation probability',
    'acs.beta': 'heuristic weight',
    'acs.rho': 'local evaporation',
    'acs.alpha': 'global evaporation',
    'acs.tau0': 'initial pheromone (0: automatic)',
    'acs.heuristic': 'best | uniform',
    'acs.patience': 'early stop after this many iterations without improvement (0: off)',
    'acs.tol': 'relative improvement that counts',
    'acs.seed': 'random seed (deterministic for a seed)',
    'acs.archive': 'best tours kept for the local search (0: graph ants only)',
    'acs.local': 'fraction of the ants sampled around the archive',
    'acs.q': 'locality of the archive sampling (rank weights)',
    'acs.xi': 'width of the archive sampling',
    'acs.restart': 'restart after this many iterations without improvement (0: never)',
    'acs.evaluations_per_gain': 'cost evaluations per searched gain when acs.iterations is 0',
    'encoding.digits': 'digits (graph lines) per gain',
    'encoding.points': 'digits before the decimal point per gain ([0]: the target default)',
    'encoding.scales': 'scale per gain ([0.0]: the Kp, Ki, Kd box from the ultimate gains of '
                       'the plant at loop.ts with loop.io_delay)',
}


def _finite_list(v: list[float]) -> str | None:
    return None if all(math.isfinite(x) for x in v) else 'must be finite'


def _tuner_check(values: dict) -> str | None:
    """The loop, cost, ACS and encoding settings together make a tuner (the model is checked
    by each tune: ``[0.0]`` means "no model yet")."""
    try:
        specs_from_parameters({k: v for k, v in values.items() if k in _TUNER_NAMES})
    except (ValueError, TypeError) as exc:
        return str(exc)
    return None


_TUNER_NAMES = frozenset(parameter_defaults())
_DEFAULTS = parameter_defaults()
PARAMS = ParamSet([
    Param('model.num', _DEFAULTS['model.num'], 'model numerator, descending powers of s '
          '[rad/s per V]', check=_finite_list),
    Param('model.den', _DEFAULTS['model.den'], 'model denominator, descending powers of s '
          '(empty or zero: no model)', check=_finite_list),
    Param('controller_node', 'fstpid_controller', 'controller node whose kp, ki, kd (ke, kde) '
          'are set'),
    Param('controller_timeout', 5.0, 'seconds to wait for the controller parameter service '
          'and its answer', 0.1, 600.0),
    Param('loop.from_controller', True, "true: read the controller's law settings (limits, "
          'filter, anti-windup, rate, ke, kde, rules) before each tune; false: use the loop.* '
          'parameters'),
    Param('target', _DEFAULTS['target'], '; '.join(
        f'{t.name}: tune {", ".join(t.gains)}' for t in controllers.TYPES.values()),
        choices=TARGETS),
    *(Param(name, default, _HELP.get(name, name),
            allow_inf=name in ('loop.i_min', 'loop.i_max'))      # -inf / inf: no clamp
      for name, default in _DEFAULTS.items()
      if name not in ('model.num', 'model.den', 'target')),
    Param('verify.enabled', True, 'after a tune, a small closed-loop step on the plant with '
          'the new gains before they stay (pmsm_acs_tuner.verify); false: apply at once'),
    Param('verify.step_fraction', 0.1, 'step of the verification, fraction of the speed range '
          'g (u_max - u_min)', 0.001, 0.5),
    Param('verify.reference', -1.0, 'operating point of the step [rad/s]; < 0: the tune\'s '
          'loop.reference', -1.0, 1e5),
    Param('verify.settle', 0.3, 'least hold of the operating point before the step [s]',
          0.001, 60.0),
    Param('verify.window', 0.0, 'each step window [s]; 0: 5 x the predicted settling (at '
          'least 0.3 s)', 0.0, 60.0),
    Param('verify.band', 0.25, 'allowed distance from the predicted response, fraction of '
          'the step (plus 4 sigma of noise)', 0.01, 10.0),
    Param('verify.max_saturated', 0.05, 'largest share of commands at a limit', 0.0, 1.0),
    Param('verify.decay', 0.5, 'the error envelope of a window\'s last third must be below '
          'this times its first third\'s', 0.01, 1.0),
    Param('verify.backoff', [0.5, 0.25], 'fractions of the change towards the new gains tried '
          'after a failure, in order ([0.0]: none)'),
    Param('verify.operating_step', True, 'gains that pass the small step also make the step '
          'from the operating point to rest and back, judged on the overshoot, settling and '
          'oscillation (the drive\'s current limit may bind there)'),
    Param('verify.max_overshoot', 15.0, 'largest overshoot of the operating step [% of the '
          'step]', 0.1, 100.0),
    Param('verify.reidentify', False, 'a verification the tuned gains do not pass as they are '
          'is learnt from: the model refitted from its closed-loop record, retuned, verified '
          'again (verify.rounds times)'),
    Param('verify.rounds', 2, 'rounds of verify.reidentify', 1, 10),
    Param('verify.plant_node', 'sim_plant', 'a plant with a `paused` parameter is resumed for '
          'the step and paused again ("" never)'),
    Param('verify.max_speed', DRIVE.max_speed, 'a speed beyond this aborts the step [rad/s]',
          0.0, 1e5),
    Param('verify.timeout', 60.0, 'longest wall time of one step [s]', 1.0, 3600.0),
    executor_param('multi', choices=('multi',),
                   why="the tune waits in its callback for the controller's answers"),
], check=_tuner_check)
"""The node's parameters: the tuner's (``parameter_defaults``) and the node's own."""

_NAMES = ['controller_node', 'controller_timeout', *_DEFAULTS]


def _fmt_db(v) -> str:
    return 'inf' if v is None else f'{v:.3g} dB'


def _fmt_deg(v) -> str:
    return 'inf' if v is None else f'{v:.3g} deg'


class AcsTunerNode(Node):
    """The ``acs_tuner`` node (see the module docstring). ``kwargs`` go to ``Node``."""

    def __init__(self, node_name: str = 'acs_tuner', **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._busy = threading.Lock()
        self._closing = threading.Event()
        self.params = declare_parameters(self, PARAMS)

        self._progress_pub = self.create_publisher(String, '~/progress', QoSProfile(depth=10))
        self._svc_group = ReentrantCallbackGroup()
        self._client_group = MutuallyExclusiveCallbackGroup()
        self._peer: dict = {}    # service type -> (client, the controller's name)
        self._plant_clients: dict = {}
        self._runner: StepRunner | None = None
        self._tuner = None
        self._overrides: dict = {}
        self._tables = None
        # the controller's clients made at start, so they are discovered before the first
        # ~/tune (a client made in the call can lose its first answer on a loaded machine)
        self._controller_service(GetParameters)
        self._controller_service(SetParametersAtomically)
        self.create_service(Trigger, '~/tune', self._on_tune, callback_group=self._svc_group)
        self.last_tune: dict = {}     # the last tune's outcome (/diagnostics)
        self.diagnostics = Diagnostics(self, self._health)
        self.get_logger().info(
            f'ready: call ~/tune to tune the controller on the current model (drive profile '
            f'{DRIVE.name!r}: loop.ts {self.params["loop.ts"]:g} s, loop.io_delay '
            f'{self.params["loop.io_delay"]:g} s)')

    # -- parameters ------------------------------------------------------------------------
    def _values(self, overrides: dict | None = None) -> dict:
        vals = {n: self.params[n] for n in _NAMES}
        vals.update(overrides or {})
        return vals

    def make_tuner(self, overrides: dict | None = None, tables=None) -> Tuner:
        """A Tuner from the current parameters, ``overrides`` (flat tuner parameter names)
        applied on top (ValueError with the reason if unusable)."""
        vals = {k: v for k, v in self._values(overrides).items() if k in parameter_defaults()}
        return tuner_from_parameters(vals, tables=tables)

    def _wait(self, client, req, what: str):
        # Call a service from inside the tune callback (the client is in its own group of
        # the multi-threaded executor) with the controller timeout.
        timeout = float(self.params['controller_timeout'])
        name = self.params['controller_node']
        if not client.wait_for_service(timeout_sec=timeout):
            raise LookupError(f'controller {name!r} unreachable (no {what} service in '
                              f'{timeout} s)')
        call = ResentCall(client, req)    # parameter services: a dropped answer is asked again
        if not call.wait(timeout):
            call.cancel()
            raise LookupError(f'controller {name!r} did not answer {what} in {timeout} s')
        res = call.result()
        if res is None:
            raise LookupError(f'controller {name!r}: no result from {what}')
        return res

    def read_controller_loop(self) -> tuple[dict, object]:
        """The controller's law settings as tuner overrides, and its fuzzy tables.

        Returns
        -------
        overrides : dict
            Flat tuner parameters (``loop.*``) from the controller's parameters.
        tables : FuzzyTables or None
            The controller's rules file, loaded (None: the packaged default).

        Raises
        ------
        LookupError
            The settings cannot be read (unreachable, no answer, missing or mistyped).
        """
        name = self.params['controller_node']
        names = list(LAW_SETTINGS)
        res = self._wait(self._controller_service(GetParameters)[0],
                         GetParameters.Request(names=names), 'get_parameters')
        if len(res.values) != len(names):
            # rclpy answers nothing at all when one name is not declared: say which.
            have = set(self._wait(self._controller_service(ListParameters)[0],
                                  ListParameters.Request(), 'list_parameters').result.names)
            missing = [n for n in names if n not in have] or names
            raise LookupError(f'controller {name!r} has no parameter(s) '
                              f'{", ".join(missing)}: cannot tell which loop runs')
        got, missing = {}, []
        for n, v in zip(names, res.values, strict=True):
            if v.type == ParameterType.PARAMETER_NOT_SET:
                missing.append(n)
                continue
            got[n] = parameter_value_to_python(v)
        if missing:
            raise LookupError(f'controller {name!r} has no parameter(s) '
                              f'{", ".join(missing)}: cannot tell which loop runs')
        overrides = {}
        for n, (target, typ) in LAW_SETTINGS.items():
            v = got[n]
            if typ is float and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if not isinstance(v, typ) or isinstance(v, bool):
                raise LookupError(f'controller {name!r}: parameter {n} has type '
                                  f'{type(v).__name__}, expected {typ.__name__}')
            if n == 'rate_hz':
                if not (math.isfinite(v) and v > 0):
                    raise LookupError(f'controller {name!r}: rate_hz {v!r} is not > 0')
                v = 1.0 / v
            if target is not None:
                overrides[target] = v
        tables = None
        if got['rules_file']:
            from pmsm_controller.rules import RulesError, load_rules
            try:
                tables = load_rules(got['rules_file'])
            except (RulesError, OSError, ValueError) as exc:
                raise LookupError(f'controller {name!r}: rules file '
                                  f'{got["rules_file"]!r} does not load: {exc}') from None
        return overrides, tables

    # -- the service -----------------------------------------------------------------------
    def _publish_progress(self, entry: dict, total: int) -> None:
        msg = {'iteration': entry['iteration'], 'iterations': total,
               'best_cost': entry['best_cost'], 'iteration_best': entry['iteration_best'],
               'iteration_median': entry['iteration_median'],
               'evaluations': entry['evaluations'], 'seconds': entry['seconds']}
        self._progress_pub.publish(String(data=json.dumps(json_safe(msg))))
        self.get_logger().info(
            f'iteration {entry["iteration"]}/{total}: best cost {entry["best_cost"]:.6g} '
            f'({entry["evaluations"]} evaluations)', throttle_duration_sec=1.0)

    _SERVICES = {GetParameters: 'get_parameters', ListParameters: 'list_parameters',
                 SetParametersAtomically: 'set_parameters_atomically'}

    def _controller_service(self, srv_type):
        """(client, controller name) of the controller's parameter service ``srv_type``, made
        once and again when ``controller_node`` changes."""
        name = self.params['controller_node']
        held = self._peer.get(srv_type)
        if held is None or held[1] != name:
            if held is not None:
                self.destroy_client(held[0])
            held = (self.create_client(srv_type, f'{name}/{self._SERVICES[srv_type]}',
                                       callback_group=self._client_group), name)
            self._peer[srv_type] = held
        return held

    def _applied_to(self) -> str:
        """The controller the gains were last sent to."""
        return self._peer[SetParametersAtomically][1]

    def _apply(self, gains: dict) -> tuple[bool, str]:
        """Set ``gains`` (floats; ``mode`` a string) on the controller in one atomic call."""
        client, name = self._controller_service(SetParametersAtomically)
        timeout = float(self.params['controller_timeout'])
        if not client.wait_for_service(timeout_sec=timeout):
            return False, f'controller {name!r} unreachable (no parameter service in {timeout} s)'
        req = SetParametersAtomically.Request()
        req.parameters = [
            Parameter(name=k, value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                   string_value=v) if isinstance(v, str) else
                      ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(v)))
            for k, v in gains.items()]
        call = ResentCall(client, req)    # the same gains again while unanswered
        if not call.wait(timeout):
            call.cancel()
            return False, f'controller {name!r} did not answer in {timeout} s'
        res = call.result()
        if res is None or not res.result.successful:
            why = res.result.reason if res is not None else 'no result'
            return False, f'controller {name!r} refused the gains: {why}'
        return True, ''

    def _record(self, tuner, result, gains: dict | None = None) -> None:
        """Keep the applied gains (``gains``, default the tune's) as the last tune
        (``pmsm experiment`` defaults to them)."""
        from .last_tune import record_last_tune

        try:
            record_last_tune(gains or result.gains, result.cost, tuner.target,
                             f'acs_tuner node {self.get_fully_qualified_name()}',
                             tuner.loop.model_summary(),
                             margins=result.margins)
        except OSError as exc:
            self.get_logger().warning(f'last tune not recorded: {exc}')

    def _on_tune(self, request, response):
        if not self._busy.acquire(blocking=False):
            response.success = False
            response.message = json.dumps({'reason': 'busy: a tune is already running'})
            return response
        try:
            self._tune(response)
        finally:
            self._busy.release()
        self._note_tune(response)
        return response

    def _note_tune(self, response) -> None:
        """Keep the outcome of a tune for ``/diagnostics``."""
        try:
            out = json.loads(response.message)
        except ValueError:
            out = {'reason': response.message}
        ver = out.get('verification') or {}
        gains = out.get('applied_gains') or out.get('gains') or {}
        margins = out.get('applied_margins') or out.get('margins') or {}
        self.last_tune = {
            'success': bool(response.success), 'applied': bool(out.get('applied', False)),
            'verification': ver.get('verdict', 'off' if response.success else ''),
            'reason': out.get('reason', '') or ver.get('reason', ''),
            **{f'gain.{k}': v for k, v in gains.items()},
            'gain_margin_db': margins.get('gain_margin_db', ''),
            'phase_margin_deg': margins.get('phase_margin_deg', '')}
        self.diagnostics.publish()

    def _health(self) -> tuple[int, str, dict]:
        """``/diagnostics``: the last tune and its verification; WARN when it was refused,
        failed or rolled back (the controller kept its gains)."""
        t = self.last_tune
        busy = self._busy.locked()
        if not t:
            return OK, 'tuning' if busy else 'no tune yet', {'busy': busy}
        values = {'busy': busy, **t}
        if not t['success']:
            return WARN, f'last tune not applied: {t["reason"]}', values
        what = f'last tune applied ({t["verification"]})'
        return OK, ('tuning; ' if busy else '') + what, values

    def _tune(self, response) -> None:
        try:
            overrides, tables, source = {}, None, 'parameters'
            if self.params['loop.from_controller']:
                try:
                    overrides, tables = self.read_controller_loop()
                    source = 'controller'
                except LookupError as exc:
                    why = (f"cannot read the controller's law settings: {exc} (set "
                           'loop.from_controller: false to tune on the loop.* parameters)')
                    response.success = False
                    response.message = json.dumps({'reason': why, 'applied': False})
                    self.get_logger().error(f'tune refused: {why}')
                    return
            self._overrides, self._tables = overrides, tables
            try:
                tuner = self.make_tuner(overrides, tables)
            except ValueError as exc:
                where = (' (with the settings read from the controller)'
                         if source == 'controller' else '')
                response.success = False
                response.message = json.dumps({'reason': f'bad input{where}: {exc}'})
                self.get_logger().error(f'tune refused: {exc}')
                return
            total = tuner.acs.iterations
            self.get_logger().info(
                f'tuning {tuner.target} ({", ".join(tuner.gain_names)}): {tuner.acs.ants} ants '
                f'x {total} iterations, {tuner.spec.n_samples} samples per evaluation')
            ctx = self.context
            try:
                result = tuner.tune(progress=lambda e: self._publish_progress(e, total),
                                    should_stop=lambda: not ctx.ok() or self._closing.is_set())
            except TuneError as exc:
                response.success = False
                response.message = json.dumps(json_safe({
                    **exc.details, 'reason': str(exc), 'applied': False,
                    'loop': asdict(tuner.spec), 'loop_source': source}))
                self.get_logger().error(f'tune {exc}')
                return
            ver = None
            final = dict(result.gains)
            if self.params['verify.enabled']:
                ver = self._verify(tuner, result)
                applied = ver['verdict'] != 'rolled_back'
                final = ver['gains'] if applied else final
                reason = '' if applied else ver['reason']
            else:
                applied, reason = self._apply(result.gains)
            out = result.to_dict(history=False)
            out.pop('settings', None)
            out.update({'applied': applied, 'controller': self._applied_to(),
                        'reason': reason, 'loop': asdict(tuner.spec), 'loop_source': source,
                        'cost_spec': asdict(tuner.cost_spec)})
            if ver is not None:
                out['verification'] = ver
                out['applied_gains'] = ver['gains']
                if applied and final != result.gains:
                    vec = [final[n] for n in tuner.gain_names]
                    out['applied_margins'] = {**tuner.margins(vec),
                                              'measured': tuner.measured_margins(vec)}
            response.success = applied
            response.message = json.dumps(json_safe(out))
            gains = ', '.join(f'{k}={v:.6g}' for k, v in result.gains.items())
            mg = result.margins
            where = (f'at {mg["rate_hz"]:g} Hz with {mg["io_delay"] * 1e3:g} ms I/O delay: gain '
                     f'margin {_fmt_db(mg["gain_margin_db"])}, phase margin '
                     f'{_fmt_deg(mg["phase_margin_deg"])}, max |pole| '
                     f'{mg["max_pole_magnitude"]:.4f}')
            if applied:
                said = '' if ver is None else f'; {ver["verdict"]} on the plant'
                self.get_logger().info(f'tuned: {gains}, cost {result.cost:.6g} in '
                                       f'{result.seconds:.2f} s; set on {self._applied_to()}; '
                                       f'{where}{said}')
                self._record(tuner, result, final)
            else:
                self.get_logger().error(f'tuned {gains} but not applied: {reason}')
            return
        except Exception as exc:  # noqa: BLE001 - a tune must never take the node down
            response.success = False
            response.message = json.dumps({'reason': f'tune failed: {exc}'})
            self.get_logger().error(f'tune failed: {exc}')


    # -- verification on the plant --------------------------------------------------------
    def _controller_values(self, names: list[str]) -> dict:
        """The controller's parameters ``names`` as Python values (LookupError if they
        cannot be read)."""
        res = self._wait(self._controller_service(GetParameters)[0],
                         GetParameters.Request(names=names), 'get_parameters')
        if len(res.values) != len(names):
            raise LookupError(f'controller {self.params["controller_node"]!r} has not all of '
                              f'{", ".join(names)}')
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values, strict=True)}

    def _plant_service(self, srv_type, service: str):
        name = self.params['verify.plant_node']
        key = (srv_type, name)
        held = self._plant_clients.get(key)
        if held is None:
            held = self.create_client(srv_type, f'{name}/{service}',
                                      callback_group=self._client_group)
            self._plant_clients[key] = held
        return held

    def _plant_paused(self, value: bool | None = None) -> bool | None:
        """The plant's ``paused`` (None: no such plant or parameter); with ``value``, set it
        first and return what it was."""
        name = self.params['verify.plant_node']
        if not name:
            return None
        ns = self.get_namespace().rstrip('/')
        full = name if name.startswith('/') else f'{ns}/{name}'
        if not any(f'{n_ns.rstrip("/")}/{n}' == full
                   for n, n_ns in self.get_node_names_and_namespaces()):
            return None
        get = self._plant_service(GetParameters, 'get_parameters')
        if not get.wait_for_service(timeout_sec=2.0):
            return None
        call = ResentCall(get, GetParameters.Request(names=['paused']))
        if not call.wait(5.0) or call.result() is None or not call.result().values:
            call.cancel()
            return None
        v = call.result().values[0]
        if v.type != ParameterType.PARAMETER_BOOL:
            return None
        was = bool(v.bool_value)
        if value is not None and value != was:
            setc = self._plant_service(SetParameters, 'set_parameters')
            req = SetParameters.Request(parameters=[Parameter(
                name='paused', value=ParameterValue(type=ParameterType.PARAMETER_BOOL,
                                                    bool_value=bool(value)))])
            call = ResentCall(setc, req)
            if not call.wait(5.0):
                call.cancel()
        return was

    def _retuner(self, overrides: dict, tables, should_stop):
        """The retune of verify.reidentify: the node's tuner on a refitted model (the
        measurement's error bound moved to that model), as ``model -> (tuner, gains)``."""
        def retune(model: dict):
            t2 = self.make_tuner({**overrides, 'model.num': model['num'],
                                  'model.den': model['den'], 'model.delay': model['delay_s']},
                                 tables)
            if t2.measurement is not None and self._tuner is not None:
                m = t2.measurement
                th = m.w * t2.spec.ts
                t2.measurement = m.for_model(self._tuner.loop.plant.response(th),
                                             t2.loop.plant.response(th))
            self.get_logger().info(f'verify: retuning on the refitted model num={model["num"]} '
                                   f'den={model["den"]} delay={model["delay_s"]:.4g} s')
            return t2, t2.tune(should_stop=should_stop, pareto=False).gains
        return retune

    def _verify(self, tuner, result) -> dict:
        """The tuned gains verified on the plant (:func:`pmsm_acs_tuner.commission.
        verify_gains`), a paused simulated plant resumed for it."""
        p = self.params
        names = list(result.gains)
        try:
            prev = self._controller_values([*names, 'mode'])
            spec = VerifySpec(step_fraction=p['verify.step_fraction'], settle=p['verify.settle'],
                              window=p['verify.window'], band=p['verify.band'],
                              max_saturated=p['verify.max_saturated'], decay=p['verify.decay'],
                              backoff=tuple(a for a in p['verify.backoff'] if a != 0.0),
                              operating_step=bool(p['verify.operating_step']),
                              max_overshoot=p['verify.max_overshoot'])
        except (LookupError, ValueError) as exc:
            return {'verdict': 'rolled_back', 'gains': {}, 'attempts': [],
                    'reason': f'not verified: {exc}'}
        if self._runner is None:
            self._runner = StepRunner(self, p['verify.max_speed'])
        self._runner.max_speed = float(p['verify.max_speed'])
        self._runner.controller = self.params['controller_node']
        was_paused = self._plant_paused(False)
        ctx = self.context
        stop = lambda: not ctx.ok() or self._closing.is_set()  # noqa: E731
        io = _RosPlant(self, float(p['verify.timeout']), stop)
        retune = (self._retuner(self._overrides, self._tables, stop)
                  if p['verify.reidentify'] else None)
        self._tuner = tuner
        try:
            ver = verify_gains(tuner, result.gains, prev, io, spec, p['verify.reference'], stop,
                               reidentify=retune, rounds=int(p['verify.rounds']))
        finally:
            if was_paused:
                self._plant_paused(True)
        ver['previous'] = prev
        self.get_logger().info(f'verification: {ver["verdict"]}: {ver["reason"]}')
        return ver

    def destroy_node(self) -> None:
        self._closing.set()          # a running tune stops after its current iteration
        super().destroy_node()


class _RosPlant:
    """The plant and the controller as :func:`pmsm_acs_tuner.commission.verify_gains` sees
    them: the node's atomic parameter call and its step runner."""

    def __init__(self, node: AcsTunerNode, timeout: float, should_stop) -> None:
        self.node = node
        self.timeout = timeout
        self.should_stop = should_stop

    def apply(self, values: dict) -> tuple[bool, str]:
        return self.node._apply(values)

    def run(self, plan, abort_limit: float):
        return self.node._runner.run(plan, abort_limit, self.timeout, self.should_stop)


def main(args=None) -> None:
    from pmsm_common.exits import exit_now

    exit_now(run_node(AcsTunerNode, 'acs_tuner', args))


if __name__ == '__main__':
    main()
