"""Node ``drift_watch``: is the model still the drive? Watch, re-identify, propose or retune.

Interfaces (relative names)::

    speed                in   sensor_msgs/JointState  velocity[0] [rad/s], effort[0] [N m]
    voltage_command      in   std_msgs/Float64        [V], the answer to each speed sample
                                                  (``command_topic``; or the plant's
                                                  ~/applied_voltage)
    identification/result in  std_msgs/String         a new identification's model (JSON)
    ~/events             out  std_msgs/String         JSON, one per step (recorded in the bag)
    /diagnostics         out  diagnostic_msgs/DiagnosticArray   OK / WARN / ERROR, 1 Hz
    ~/rearm              srv  std_srvs/Trigger        watch afresh (after a fault, say)

Each speed sample is paired with the command that answers it (:class:`pmsm_identification.
drift.Pairing`: the two topics can reach this node in either order; the offset between their
counts is found once from the data, and found afresh, the watch with it, when messages were
lost). The pairs go to
:class:`pmsm_identification.drift.DriftWatch`
(the model's residual, its CUSUM at the stated false-alarm rate ``watch.arl_s``) and
:class:`pmsm_identification.drift.FaultWatch` 20 times a second. The model: the tuner's
``model.*`` parameters (``model_source: tuner``, read at start and after a retune), the
identification's ``~/result`` when one comes, or this node's own ``model.*``
(``model_source: parameters``).

On an alarm (WARN, the estimated change on ``/diagnostics`` and ``~/events``) the watch waits
``reid.window`` s of the loop after it and refits the model from them
(:func:`pmsm_identification.drift.refit_window`); then, by ``retune``:

* ``off``: the re-identified model is logged and published, nothing else;
* ``propose``: also the tuner's ``model.*`` it would set, as a proposal (nothing is set);
* ``apply``: the tuner's ``model.*`` set atomically with ``verify.enabled: true`` (and
  ``cost.min_phase_margin_deg`` from ``retune.min_phase_margin_deg``), its ``~/tune``
  called, the answer's verification (verified / backed_off / rolled_back) logged, published
  and put on ``/diagnostics``.

The watch then watches the re-identified model. A change no retune can handle (the drive at
its torque limit ``fault.torque_limit`` for ``fault.limit_time``, a stalled motor) is an
ERROR: the controller's mode is set to ``off`` through its parameter service (the handover
the identification uses), so the plant's command watchdog applies 0 V after its
``command_timeout``; nothing is retuned, and the ERROR stays until ``~/rearm``.
"""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
from pmsm_common.drive import DRIVE
from pmsm_common.params import Param, ParamSet
from pmsm_common.ros_diagnostics import ERROR, OK, WARN, Diagnostics
from pmsm_common.ros_runtime import (
    PUB_QOS,
    ResentCall,
    declare_parameters,
    executor_param,
    run_node,
)
from pmsm_identification.drift import (
    DriftWatch,
    FaultWatch,
    Pairing,
    PoorExcitation,
    Predictor,
    WatchSettings,
    refit_window,
)
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

__all__ = ['DriftWatchNode', 'PARAMS', 'main', 'RETUNE']

RETUNE = ('off', 'propose', 'apply')
SOURCES = ('tuner', 'identification', 'parameters')
PERIOD = 0.05
"""How often the buffered samples are watched [s] (steady clock)."""
_SIGMA_MIN = DRIVE.converters.ai_lsb * DRIVE.speed_per_volt / math.sqrt(12.0)


def _finite_list(v) -> str | None:
    return None if all(math.isfinite(x) for x in v) else 'must be finite'


PARAMS = ParamSet([
    Param('model_source', 'tuner', 'where the model comes from: tuner (its model.*) | '
          'identification (its ~/result) | parameters (model.* here)', choices=SOURCES,
          read_only=True),
    Param('model.num', [0.0], 'model numerator [rad/s per V] (model_source parameters)',
          check=_finite_list),
    Param('model.den', [0.0], 'model denominator (model_source parameters)',
          check=_finite_list),
    Param('model.delay', 0.0, 'model input delay [s] (model_source parameters; < 0: none)'),
    Param('tuner_node', 'acs_tuner', 'the tuner whose model.* are read and set'),
    Param('controller_node', 'fstpid_controller', 'the controller put in mode off on a fault'),
    Param('command_topic', 'voltage_command', "the drive's input: voltage_command, or the "
          "plant side's ~/applied_voltage (what the drive got: a command that came after "
          'its deadline acts a period later)', read_only=True),
    Param('identification_topic', 'identification/result', 'the identification result'),
    Param('rate_hz', DRIVE.rate_hz, 'loop rate [Hz]', 1.0, 2e4, read_only=True),
    Param('watch.block', 20, 'CUSUM block [samples]', 2, 10000, read_only=True),
    Param('watch.settle', 1.0, 'after a start or a new model, the predictor runs this long '
          'before the calibration [s]', 0.0, 600.0, read_only=True),
    Param('watch.calibrate', 4.0, 'noise and block statistics measured over this long at '
          'the start [s]', 0.1, 600.0, read_only=True),
    Param('watch.arl_s', 1.0e7, 'average run length to a false alarm [s] (the stated false-'
          'alarm rate is its inverse)', 1.0, 1e12, read_only=True),
    Param('watch.shift', 3.0, 'increase of the block statistic the CUSUM is tuned for '
          '[standard deviations]', 0.1, 100.0, read_only=True),
    Param('watch.offset_tau', 2.0, "time constant of the residual's slow offset [s]", 0.01,
          1e4, read_only=True),
    Param('watch.sigma_min', _SIGMA_MIN, 'floor of the noise estimate [rad/s] (default the '
          "ADC's step / sqrt(12))", 1e-9, 1e3, read_only=True),
    Param('reid.window', 2.0, 'seconds of the loop after an alarm the model is refitted '
          'from [s]', 0.2, 10.0),
    Param('reid.burn', 0.3, 'start of the window not scored [s]', 0.0, 5.0),
    Param('reid.min_excitation', 0.02, "the command's standard deviation below which the "
          'window is too poor to refit from [V]', 1e-6, 10.0),
    Param('retune', 'propose', 'after a re-identification: off (log it) | propose (publish '
          "the tuner's model.* it would set) | apply (set them, call ~/tune with "
          'verification)', choices=RETUNE),
    Param('retune.min_phase_margin_deg', 55.0, "the tuner's cost.min_phase_margin_deg for a "
          'retune [deg] (0: the tuner\'s own): the model refitted from the loop has no '
          'measured frequency response and less lag than the drive; 10 deg above the '
          "commissioning's 45 keep 45 on the drive itself (doc/drift.md)", 0.0, 89.0),
    Param('tune_timeout', 300.0, "seconds to wait for the tuner's ~/tune [s]", 1.0, 3600.0),
    Param('service_timeout', 5.0, 'seconds to wait for a parameter service [s]', 0.1, 600.0),
    Param('fault.torque_limit', 0.0, "the drive's torque limit [N m] (its current limit "
          'times the torque constant; 0: not checked)', 0.0, 1e4),
    Param('fault.limit_time', 0.2, 'at the torque limit this long is a fault [s]', 1e-3,
          60.0),
    Param('fault.stall_speed', 1.0, 'a stall: |speed| at most this [rad/s] ...', 0.0, 1e4),
    Param('fault.stall_command', 0.5, '... under |command| at least this [V] ...', 0.0,
          1e3),
    Param('fault.stall_time', 0.5, '... for this long [s]', 1e-3, 60.0),
    executor_param('events', why='events: the cheapest at the loop rate'),
])
"""The node's parameters."""


def _value(v) -> ParameterValue:
    if isinstance(v, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
    if isinstance(v, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=v)
    if isinstance(v, (list, tuple)):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                              double_array_value=[float(x) for x in v])
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(v))


class DriftWatchNode(Node):
    """The ``drift_watch`` node (module docstring); ``kwargs`` go to ``Node``."""

    def __init__(self, node_name: str = 'drift_watch', **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.params = p = declare_parameters(self, PARAMS)
        self.ts = 1.0 / float(p['rate_hz'])
        self.settings = WatchSettings(
            block=int(p['watch.block']), calibrate=float(p['watch.calibrate']),
            arl_s=float(p['watch.arl_s']), shift=float(p['watch.shift']),
            offset_tau=float(p['watch.offset_tau']), sigma_min=float(p['watch.sigma_min']),
            settle=float(p['watch.settle']))
        self._lock = threading.Lock()
        self.pairing: Pairing | None = None
        self._stamps = np.zeros(0)        # the watch's samples' stamps, as its history
        self.samples = 0
        self.model: dict | None = None
        self.watch: DriftWatch | None = None
        self.faults = FaultWatch(self.ts, float(p['fault.torque_limit']),
                                 limit_time=float(p['fault.limit_time']),
                                 stall_speed=float(p['fault.stall_speed']),
                                 stall_command=float(p['fault.stall_command']),
                                 stall_time=float(p['fault.stall_time']))
        self.state = 'no model'      # no model | watching | collecting | refitting | fault
        self.fault: str | None = None
        self.change: dict | None = None
        self.reidentified: dict | None = None
        self.retune_result: dict | None = None
        self.note = ''               # the last step's word (a refit refused, a tune...)
        self.alarms = 0
        self._alarm_at = 0           # samples seen by the watch at the alarm
        self._worker: threading.Thread | None = None
        self._closing = threading.Event()
        self.pub_events = self.create_publisher(String, '~/events', QoSProfile(depth=100))
        # the publishers keep 1000 samples (PUB_QOS): so do these readers, so a watch behind
        # for a moment loses nothing (a lost sample shifts the pairing)
        self.create_subscription(JointState, 'speed', self._on_speed, PUB_QOS)
        self.create_subscription(Float64, p['command_topic'], self._on_command, PUB_QOS)
        self.create_subscription(
            String, p['identification_topic'], self._on_identification,
            QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.create_service(Trigger, '~/rearm', self._on_rearm)
        self._peers: dict = {}
        # every client made at start: discovered before it is needed, and known to the
        # executor (an EventsExecutor takes no entity made after the node was added)
        tuner, ctl = p['tuner_node'], p['controller_node']
        self._client(GetParameters, tuner, 'get_parameters')
        self._client(SetParametersAtomically, tuner, 'set_parameters_atomically')
        self._client(Trigger, tuner, 'tune')
        self._client(SetParameters, ctl, 'set_parameters')
        self.diagnostics = Diagnostics(self, self._health)
        self.create_timer(PERIOD, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        if p['model_source'] == 'parameters':
            self._set_model({'num': p['model.num'], 'den': p['model.den'],
                             'delay_s': max(float(p['model.delay']), 0.0)}, 'parameters')
        elif p['model_source'] == 'tuner':
            self._start(self._read_tuner_model)
        self.get_logger().info(
            f'drift_watch ready: model from {p["model_source"]}, retune {p["retune"]}, '
            f'false alarms at most every {self.settings.arl_s:g} s on average (CUSUM '
            f'threshold {self._threshold():.3g})')

    # -- model ------------------------------------------------------------------------------
    def _threshold(self) -> float:
        from pmsm_identification.drift import cusum_threshold

        s = self.settings
        return cusum_threshold(s.arl_s / (s.block * self.ts), s.shift)

    def _set_model(self, model: dict, source: str) -> bool:
        """Watch ``model`` ({num, den, delay_s}) from now; False (said why) if it is none."""
        num = [float(x) for x in model['num']]
        den = [float(x) for x in model['den']]
        if not any(num) or not any(den):
            return False
        try:
            watch = DriftWatch((num, den), self.ts, float(model.get('delay_s', 0.0)),
                               settings=self.settings)
        except (ValueError, TypeError) as exc:
            self._event('model_refused', source=source, reason=str(exc))
            self.get_logger().error(f'model from {source} not watched: {exc}')
            return False
        delay = float(model.get('delay_s', 0.0))
        with self._lock:
            self.model = {'num': num, 'den': den, 'delay_s': delay}
            self.watch = watch
            if self.pairing is None:
                self.pairing = Pairing(lambda: Predictor((num, den), self.ts, delay),
                                       align_n=int(round(0.5 / self.ts)))
            if self.state != 'fault':
                self.state = 'watching'
        self._event('model', source=source, **self.model)
        self.get_logger().info(f'watching the model from {source}: num={num} den={den} '
                               f'delay={self.model["delay_s"]:.4g} s')
        return True

    def _on_identification(self, msg: String) -> None:
        if self.params['model_source'] == 'parameters':
            return
        try:
            from pmsm_identification.modelio import tuner_parameters

            tp = tuner_parameters(json.loads(msg.data))
        except (ValueError, KeyError, StopIteration, TypeError) as exc:
            self.get_logger().warning(f'identification result not read: {exc}')
            return
        self._set_model({'num': tp['model.num'], 'den': tp['model.den'],
                         'delay_s': max(tp['model.delay'], 0.0)}, 'identification')

    def _client(self, srv_type, node: str, service: str):
        key = (srv_type, node, service)
        if key not in self._peers:
            self._peers[key] = self.create_client(srv_type, f'{node}/{service}')
        return self._peers[key]

    def _wait(self, fut, timeout: float) -> bool:
        """Wait (in the worker thread) for a service's answer while the executor serves it."""
        answered = threading.Event()
        fut.add_done_callback(lambda _f: answered.set())
        deadline = time.monotonic() + timeout
        while not answered.wait(0.1):
            if self._closing.is_set() or time.monotonic() > deadline:
                return False
        return True

    def _read_tuner_model(self) -> None:
        node = self.params['tuner_node']
        cli = self._client(GetParameters, node, 'get_parameters')
        while not self._closing.is_set() and self.model is None:
            if cli.wait_for_service(timeout_sec=1.0):
                call = ResentCall(cli, GetParameters.Request(
                    names=['model.num', 'model.den', 'model.delay']))
                if call.wait(float(self.params['service_timeout'])):
                    res = call.result()
                    if res is not None and len(res.values) == 3:
                        v = [parameter_value_to_python(x) for x in res.values]
                        if self._set_model({'num': list(v[0]), 'den': list(v[1]),
                                            'delay_s': max(float(v[2]), 0.0)}, 'tuner'):
                            return
                else:
                    call.cancel()
            self._closing.wait(2.0)

    # -- the loop's samples -----------------------------------------------------------------
    def _on_speed(self, msg: JointState) -> None:
        if not msg.velocity:
            return
        e = float(msg.effort[0]) if msg.effort else math.nan
        with self._lock:
            if self.pairing is not None:
                st = msg.header.stamp
                self.pairing.speed(float(msg.velocity[0]), e, st.sec + st.nanosec * 1e-9)

    def _on_command(self, msg: Float64) -> None:
        with self._lock:
            if self.pairing is not None:
                self.pairing.command(float(msg.data))

    def _tick(self) -> None:
        with self._lock:
            if self.pairing is None:
                return
            buf, realign = self.pairing.take()
            watch = self.watch
            state = self.state
        if realign and watch is not None and state == 'watching':
            self._event('realigned', samples=self.samples)
            self._rearm_watch(None)      # messages were lost: watch afresh
            return
        if not buf or watch is None or state == 'fault':
            return
        a = np.asarray(buf, dtype=float)
        u, y, e = a[:, 0], a[:, 1], a[:, 2]
        self.samples += u.size
        self._stamps = np.concatenate([self._stamps, a[:, 3]])[-watch._keep:]
        why = self.faults.update(u, y, e)
        if why is not None:
            self._on_fault(why)
            return
        watch.update(u, y)
        if state == 'watching' and watch.alarm[0]:
            ch = watch.change(0)
            with self._lock:
                self.state = 'collecting'
                self.change = {**ch.as_dict(), 'alarm_stamp': self._stamp_of(watch,
                                                                             watch.alarm_n[0]),
                               'onset_stamp': self._stamp_of(watch, watch.onset_n[0])}
                self._alarm_at = watch.n
                self.alarms += 1
            self._event('drift_detected', **self.change, sigma=float(watch.sigma[0]))
            self.get_logger().warn(
                f'model drift detected at {ch.alarm_s:.3f} s of the watch (onset '
                f'{ch.onset_s:.3f} s): residual {ch.residual_rms:.3g} sigma, gain factor '
                f'{ch.gain_factor:.3g}; re-identifying from the next '
                f'{self.params["reid.window"]:g} s of the loop')
        elif state == 'collecting':
            need = int(round(float(self.params['reid.window']) / self.ts))
            if watch.n - self._alarm_at >= need:
                uw = watch.u_hist[0, -need:].copy()
                yw = watch.y_hist[0, -need:].copy()
                with self._lock:
                    self.state = 'refitting'
                self._start(lambda: self._reidentify(uw, yw))

    def _stamp_of(self, watch: DriftWatch, n: int) -> float:
        """The stamp of the watch's sample ``n`` (its count from the start) [s], NaN when it
        is no longer kept."""
        back = watch.n - int(n) + 1
        return float(self._stamps[-back]) if 0 < back <= self._stamps.size else math.nan

    def _start(self, target) -> None:
        self._worker = threading.Thread(target=target, name='drift_watch_worker', daemon=True)
        self._worker.start()

    # -- re-identification and retune (worker thread) ---------------------------------------
    def _reidentify(self, u: np.ndarray, y: np.ndarray) -> None:
        p = self.params
        m = self.model
        try:
            res = refit_window(m['num'], m['den'], m['delay_s'], self.ts, u, y,
                               burn=float(p['reid.burn']),
                               min_excitation=float(p['reid.min_excitation']))
        except (PoorExcitation, ValueError) as exc:
            self.note = f're-identification refused: {exc}'
            self._event('reidentification_refused', reason=str(exc))
            self.get_logger().warn(self.note + '; watching the model again')
            self._rearm_watch(None)
            return
        self.reidentified = res
        self._event('reidentified', **res)
        pole = complex(*res['dominant_pole'])
        self.get_logger().info(
            f're-identified from {u.size} samples of the loop: num={res["num"]} '
            f'den={res["den"]} delay={res["delay_s"]:.4g} s, static gain '
            f'{res["static_gain"]:.4g} rad/s per V, dominant pole {pole:.4g}, fit '
            f'{res["fit_percent"]:.1f} %')
        model = {'num': res['num'], 'den': res['den'], 'delay_s': res['delay_s']}
        tuner_params = {'model.num': res['num'], 'model.den': res['den'],
                        'model.delay': res['delay_s']}
        mode = p['retune']
        if mode == 'propose':
            self.note = 'retune proposed (not applied): the tuner\'s model.* in ~/events'
            self._event('proposal', tuner_node=p['tuner_node'], parameters=tuner_params)
            self.get_logger().info(f'proposal for {p["tuner_node"]}: {tuner_params}')
        elif mode == 'apply':
            # the measured frequency response was the drive's before the change: none now
            pm = float(p['retune.min_phase_margin_deg'])
            self._retune({**tuner_params, 'model.ts': self.ts,
                          **({'cost.min_phase_margin_deg': pm} if pm > 0 else {}),
                          **{k: [0.0] for k in ('model.frf.w', 'model.frf.re', 'model.frf.im',
                                                'model.frf.coherence', 'model.band',
                                                'model.error_bound')}})
        else:
            self.note = 're-identified (retune off)'
        self._rearm_watch(model)

    def _retune(self, tuner_params: dict) -> None:
        p = self.params
        node = p['tuner_node']
        timeout = float(p['service_timeout'])
        setc = self._client(SetParametersAtomically, node, 'set_parameters_atomically')
        if not setc.wait_for_service(timeout_sec=timeout):
            self._retune_done({'applied': False, 'reason': f'tuner {node!r} unreachable'})
            return
        req = SetParametersAtomically.Request(parameters=[
            Parameter(name=k, value=_value(v)) for k, v in
            {**tuner_params, 'verify.enabled': True}.items()])
        call = ResentCall(setc, req)
        if not call.wait(timeout) or call.result() is None:
            call.cancel()
            self._retune_done({'applied': False, 'reason': f'tuner {node!r} did not answer'})
            return
        if not call.result().result.successful:
            self._retune_done({'applied': False, 'reason': f'tuner {node!r} refused the model: '
                               f'{call.result().result.reason}'})
            return
        self._event('retune_requested', tuner_node=node, parameters=tuner_params)
        self.get_logger().info(f'{node}: model set; calling ~/tune with verification')
        tune = self._client(Trigger, node, 'tune')
        if not tune.wait_for_service(timeout_sec=timeout):
            self._retune_done({'applied': False, 'reason': f'tuner {node!r}: no ~/tune'})
            return
        fut = tune.call_async(Trigger.Request())
        if not self._wait(fut, float(p['tune_timeout'])) or fut.result() is None:
            self._retune_done({'applied': False, 'reason': f'tuner {node!r}: no answer to '
                               f'~/tune in {p["tune_timeout"]:g} s'})
            return
        try:
            out = json.loads(fut.result().message)
        except ValueError:
            out = {'reason': fut.result().message}
        ver = out.get('verification') or {}
        self._retune_done({
            'applied': bool(fut.result().success), 'verdict': ver.get('verdict', ''),
            'reason': out.get('reason', '') or ver.get('reason', ''),
            'gains': out.get('applied_gains') or out.get('gains') or {},
            'margins': out.get('applied_margins') or out.get('margins') or {}})

    def _retune_done(self, result: dict) -> None:
        self.retune_result = result
        self._event('retune', **result)
        if result['applied']:
            self.note = f'retuned: {result.get("verdict") or "applied"}'
            self.get_logger().info(f'retune {result.get("verdict", "")}: gains '
                                   f'{result.get("gains")}')
        else:
            self.note = f'retune not applied: {result["reason"]}'
            self.get_logger().error(self.note)

    def _rearm_watch(self, model: dict | None) -> None:
        with self._lock:
            if self.watch is None:
                return
            if model is not None:
                self.model = dict(model)
                self.watch.rearm((model['num'], model['den']), model['delay_s'])
            else:
                self.watch.rearm()
            if self.state != 'fault':
                self.state = 'watching'

    # -- faults -----------------------------------------------------------------------------
    def _on_fault(self, why: str) -> None:
        with self._lock:
            if self.state == 'fault':
                return
            self.state = 'fault'
            self.fault = why
        self.get_logger().error(f'{why}: no retune; controller mode off, the plant\'s '
                                'command watchdog applies 0 V')
        self._event('fault', reason=why)
        self._start(self._safe_state)

    def _safe_state(self) -> None:
        node = self.params['controller_node']
        cli = self._client(SetParameters, node, 'set_parameters')
        ok = False
        if cli.wait_for_service(timeout_sec=float(self.params['service_timeout'])):
            call = ResentCall(cli, SetParameters.Request(parameters=[
                Parameter(name='mode', value=_value('off'))]))
            ok = call.wait(float(self.params['service_timeout'])) and \
                call.result() is not None and call.result().results[0].successful
            if not ok:
                call.cancel()
        self._event('safe_state', controller=node, mode_off=bool(ok))
        if not ok:
            self.get_logger().error(f'could not set {node!r} to mode off')

    def _on_rearm(self, request, response):
        with self._lock:
            self.fault = None
            self.state = 'watching' if self.watch is not None else 'no model'
            self.change = None
        self._rearm_watch(None)
        self._event('rearmed')
        response.success = True
        response.message = f'watching afresh ({self.state})'
        return response

    # -- reports ----------------------------------------------------------------------------
    def _event(self, kind: str, **fields) -> None:
        msg = {'event': kind, 'stamp': self.get_clock().now().nanoseconds * 1e-9, **fields}
        try:
            self.pub_events.publish(String(data=json.dumps(msg, default=float)))
        except Exception:  # noqa: BLE001 - an event at shutdown is best effort
            if self.context.ok():
                raise

    def _health(self) -> tuple[int, str, dict]:
        w = self.watch
        values = {'state': self.state, 'samples': self.samples,
                  'realigned': self.pairing.realigned if self.pairing else 0,
                  'alarms': self.alarms,
                  'retune': self.params['retune']}
        if w is not None:
            values.update({'residual': float(w.z_last[0]), 'cusum': float(w.g[0]),
                           'threshold': w.h, 'sigma': float(w.sigma[0]),
                           'calibrated': w.calibrated, 'false_alarm_arl_s':
                           self.settings.arl_s})
        if self.change:
            values.update({f'change.{k}': v for k, v in self.change.items()})
        if self.reidentified:
            r = self.reidentified
            values.update({'reid.static_gain': r['static_gain'],
                           'reid.dominant_pole_re': r['dominant_pole'][0],
                           'reid.dominant_pole_im': r['dominant_pole'][1],
                           'reid.fit_percent': r['fit_percent']})
        if self.retune_result:
            values.update({'retune.applied': self.retune_result['applied'],
                           'retune.verdict': self.retune_result.get('verdict', '')})
        if self.state == 'fault':
            return ERROR, f'{self.fault}: 0 V, no retune (~/rearm to watch again)', values
        if self.state == 'no model':
            return WARN, 'no model to watch yet', values
        if self.state in ('collecting', 'refitting'):
            return WARN, 'model drift detected: re-identifying', values
        if self.alarms and self.retune_result is None and self.params['retune'] != 'off' \
                and self.reidentified is not None and self.params['retune'] == 'propose':
            return WARN, 'model drifted: ' + self.note, values
        if self.retune_result is not None and not self.retune_result['applied']:
            return WARN, self.note, values
        if w is not None and not w.calibrated:
            return OK, 'calibrating', values
        return OK, 'model holds' + (f' ({self.note})' if self.note else ''), values

    def destroy_node(self) -> None:
        self._closing.set()
        super().destroy_node()


def main(args=None) -> None:
    from pmsm_common.exits import exit_now

    exit_now(run_node(DriftWatchNode, 'drift_watch', args))


if __name__ == '__main__':
    main()
