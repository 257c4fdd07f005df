"""Node ``identification``: chirp experiment, NLS fit of every structure, validation, model out.

Interfaces (relative names)::

    speed            in   sensor_msgs/JointState  velocity[0] [rad/s], stamp = sample time
    voltage_command  out  std_msgs/Float64        [V], only while an experiment runs
    ~/identify       srv  std_srvs/Trigger        run the whole identification
    ~/result         out  std_msgs/String         JSON: the last result (every candidate, the
                                                  measured frequency response, trusted band,
                                                  error bound), transient local

``~/identify`` does, in order:

1. builds the chirp (eq. 1) and the step, square and sine inputs and checks them against the
   DAC range (nothing is sent when one leaves it). That they fit the loop rate ``rate_hz``
   (default the drive profile's) is a parameter check: a chirp end (or sine) above 0.4
   ``rate_hz``, or a step or square hold shorter than 5 samples, is refused when set (at
   start-up: one line, exit 2), and one above 0.25 ``rate_hz`` logs a warning
   (:mod:`pmsm_identification.excitation`); ``chirp.f1`` defaults to
   ``min(60 Hz, 0.25 rate_hz)``. The inputs are built at the period of the samples, and
   refused again (the run aborts) if they do not fit it;
2. reads the controller's ``mode`` (node ``controller_node``) and sets it to ``off`` through the
   standard parameter services (a missing controller is noted, not an error);
3. for each experiment: holds the input's first value for ``settle_time`` of sample time (the
   plant comes to rest there), then plays the input, answering EACH ``speed`` sample with
   EXACTLY ONE ``voltage_command`` from the subscription callback. That drives the lockstep
   plant and works as well with a wall-clock plant. Sample ``n``'s speed is paired with the
   command answering it, ``u[n]``, which the plant holds over ``[n Ts, (n+1) Ts)``. The
   experiments run back to back as one plan: the callback itself goes from a settle to its
   input and from an input to the next settle, on the sample that completes the step before,
   so a lockstep identification is the same sample for sample in every run, whatever the
   load (the plant's noise and I/O jitter are drawn per sample). The inputs are built at
   ``rate_hz``; the sample period ``Ts``, the median stamp difference seen while settling,
   must agree within 5 % (else the plan runs again at ``Ts``);
4. restores the controller's mode, fits every structure on the chirp record
   (:func:`pmsm_identification.validation.identify`, in a worker thread), validates on the
   other records and chooses one model;
5. writes the model YAML (``model_path``, atomically) and the figures (``figure_dir``): by
   default ``<ROS home>/pmsm/identification/pmsm_model.yaml`` and ``identification_figures/``
   beside it (ROS home: ``$ROS_HOME`` or ``~/.ros``; a relative path is taken under that
   folder, never under the current directory: :func:`pmsm_identification.modelio.output_paths`),
   sets
   ``model.num`` and ``model.den`` [rad/s per V] on node ``tuner_node`` atomically (a missing
   tuner is noted in the answer), and answers ``success=True`` with a JSON summary (the
   chosen model with its ``delay_samples`` and ``ts``: the input delay is searched in
   ``0..max_delay`` samples, default 5, and chosen by the parsimony rule). The figures are
   drawn after the answer, on the fit's worker (``figures`` in the answer: how many, in
   ``figure_dir``; :attr:`IdentificationNode.figures_done` their future, a log line when
   written): they took four times the fit, and nothing the answer carries needs them.

Safety: a speed sample beyond ``max_speed`` (or non-finite) or a command outside
``[dac_min, dac_max]`` aborts the experiment: that sample is answered with 0 V, the node keeps
answering 0 V until the controller's mode is restored, and the answer is ``success=False``
with the reason. No sample for ``sample_timeout`` [s] aborts too. A request while one runs
answers busy at once. After any failure the previous model (file and tuner) stays in force.

The service callback is a coroutine: it waits by polling its own state on short one-shot
timers, so the speed subscription keeps running in any executor (``main`` uses a
SingleThreadedExecutor; the fit runs in a worker thread). Before the first experiment one
speed sample is left unanswered on purpose to resynchronize a lockstep plant (see
``_run_plan``).
"""

from __future__ import annotations

import concurrent.futures
import json
import math
import threading
import time
import traceback
from pathlib import Path

import numpy as np
import rclpy
import rclpy.executors
from pmsm_common.drive import DRIVE
from pmsm_common.params import Param, ParamSet
from pmsm_common.ros_diagnostics import ERROR, OK, WARN, Diagnostics
from pmsm_common.ros_runtime import (
    LOOP_QOS,
    RESEND_AFTER,
    ResentCall,
    declare_parameters,
    executor_param,
    run_node,
    spin,
)
from pmsm_common.ros_view_tap import tapped_publisher, view_rate_param
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from pmsm_identification import (
    excitation,
    families,
    frequency,
    limits,
    modelio,
    nls,
    validation,
)

SIGNALS = ('step', 'square', 'sine')


def _signals_check(v: list[str]) -> str | None:
    bad = sorted(set(v) - set(SIGNALS))
    return f'unknown validation signals {bad}' if bad else None


def _structures_check(v: list[str]) -> str | None:
    try:
        [nls.parse_structure(s) for s in v]
    except ValueError as e:
        return str(e)
    return 'structures is empty' if not v else None


def _min_samples_check(v: int) -> str | None:
    return 'must be >= 10' if v < 10 else None


def _v(name: str, default: float, text: str, lo: float = -10.0, hi: float = 10.0) -> Param:
    return Param(name, default, text, lo, hi)


def chirp_input(values, ts: float, lo: float = -math.inf, hi: float = math.inf,
                amplitude: float | None = None) -> np.ndarray:
    """The chirp of eq. (1) of the parameter ``values`` at period ``ts`` [s] (``amplitude``
    [V] in place of ``chirp.amplitude``), followed by ``chirp.tail`` seconds at its first
    value, inside ``[lo, hi]`` [V]."""
    p = values.__getitem__
    spec = excitation.ChirpSpec(f0=p('chirp.f0'), f1=p('chirp.f1'),
                                duration=p('chirp.duration'),
                                amplitude=p('chirp.amplitude') if amplitude is None
                                else float(amplitude),
                                offset=p('chirp.offset'), phi0=p('chirp.phi0'))
    u = excitation.chirp(spec, ts, lo, hi)
    tail = int(round(float(p('chirp.tail')) / ts))
    return np.concatenate([u, np.full(tail, u[0])]) if tail > 0 else u


def make_inputs(values, ts: float, lo: float = -math.inf, hi: float = math.inf
                ) -> dict[str, np.ndarray]:
    """The chirp (with its tail) and the validation inputs of the parameter ``values`` at
    period ``ts`` [s], inside ``[lo, hi]`` [V] (``ValueError`` from
    :mod:`pmsm_identification.excitation` otherwise, or when a signal does not fit the
    rate)."""
    p = values.__getitem__
    dur = p('validation.duration')
    out = {'chirp': chirp_input(values, ts, lo, hi)}
    makers = {
        'step': lambda: excitation.step(dur, ts, p('step.initial'), p('step.final'),
                                        p('step.t_step'), lo, hi),
        'square': lambda: excitation.square(dur, ts, p('square.low'), p('square.high'),
                                            p('square.frequency'), lo, hi),
        'sine': lambda: excitation.sine(dur, ts, p('sine.offset'), p('sine.amplitude'),
                                        p('sine.frequency'), lo, hi),
    }
    for name in p('validation.signals'):
        out[name] = makers[name]()
    return out


def rate_warnings(values, rate_hz: float) -> list[str]:
    """Warnings for signal frequencies between 0.25 and 0.4 of ``rate_hz``
    (:func:`pmsm_identification.excitation.band_limit`)."""
    out = []
    for name, f in (('chirp.f1', values['chirp.f1']), ('chirp.f0', values['chirp.f0']),
                    ('sine.frequency', values['sine.frequency'])):
        if name != 'sine.frequency' or 'sine' in values['validation.signals']:
            try:
                w = excitation.band_limit(f, rate_hz, name)
            except ValueError:
                continue
            if w:
                out.append(w)
    return out


def _rate_check(v: dict) -> str | None:
    """The chirp and the validation signals fit the loop rate ``rate_hz`` (their band below
    0.4 of it, every hold at least 5 samples; the DAC range is checked per run)."""
    try:
        make_inputs(v, 1.0 / v['rate_hz'])
    except ValueError as e:
        return f'at rate_hz {v["rate_hz"]:g} Hz: {e}'
    return None


PARAMS = ParamSet([
    Param('rate_hz', DRIVE.rate_hz, 'loop rate the experiments are designed for [Hz] (the '
          'plant sets the period; the chirp and the validation signals must fit this rate)',
          1.0, 2e4, read_only=True),
    view_rate_param(),
    Param('controller_node', 'fstpid_controller', 'controller whose mode is set off meanwhile'),
    Param('tuner_node', 'acs_tuner', 'node that receives model.num / model.den'),
    Param('plant_node', 'sim_plant', 'plant whose ~/reset is called first (reset_plant)'),
    Param('reset_plant', False, 'call <plant_node>/reset before the first experiment if '
          'present'),
    Param('model_path', '', 'model YAML written after a successful run; empty: <ROS home>/'
          'pmsm/identification/pmsm_model.yaml; relative: under <ROS home>/pmsm/identification'),
    Param('figure_dir', '', 'PNG figures; empty: <model_path dir>/identification_figures'),
    Param('figures', True, 'write the PNG figures'),
    Param('chirp.f0', 0.2, 'chirp start frequency [Hz]', 1e-3, 1e4),
    Param('chirp.f1', excitation.ChirpSpec.for_rate(DRIVE.rate_hz).f1,
          'chirp end frequency [Hz], at most 0.4 rate_hz (default min(60, 0.25 rate_hz))',
          1e-3, 1e4),
    Param('chirp.duration', 8.0, 'chirp duration [s]', 0.01, 3600.0),
    _v('chirp.amplitude', 0.5, 'chirp amplitude [V] (small: the drive must stay off its '
       'current limit; see chirp.adapt)', 0.0),
    _v('chirp.offset', 2.5, 'chirp offset [V]'),
    _v('chirp.phi0', 0.0, 'chirp initial phase [rad]'),
    Param('chirp.tail', 0.3, 'hold of the chirp\'s first value after it [s], part of the '
          'record: the drive comes back to rest, so the frequency response has no leakage',
          0.0, 3600.0),
    Param('chirp.adapt', True, 'when the drive sat at its torque limit in more than '
          'chirp.max_limited_percent of the chirp, repeat it at half the amplitude (down to '
          'chirp.min_amplitude); false: refuse at once'),
    Param('chirp.max_limited_percent', 1.0, 'most of the chirp the drive may spend at its '
          'torque limit [%] (needs the torque: effort of the speed samples)', 0.0, 100.0),
    _v('chirp.min_amplitude', 0.1, 'smallest amplitude chirp.adapt goes down to [V]', 0.0),
    Param('torque_limit', 0.0, "the drive's torque limit [N m] (its current limit times the "
          "torque constant); 0: the largest |effort| of the record, counted where it stays "
          'flat (pmsm_identification.limits)', 0.0, 1e4),
    Param('frf.points', 120, 'frequencies of the measured frequency response (log grid)',
          8, 2000),
    Param('frf.bandwidth', 0.08, 'relative half-width of its frequency averaging', 0.005,
          0.45),
    Param('frf.min_coherence', 0.9, 'least coherence of a trusted point', 0.0, 1.0),
    Param('frf.max_error', 0.3, "largest model error |P_model / H - 1| in the trusted band",
          0.0, 10.0),
    Param('frf.phase_tol', 5.0, 'RMS phase error [deg] around the crossover within which a '
          'candidate agrees with the measurement', 0.0, 180.0),
    Param('frf.gain_tol', 1.5, 'RMS gain error [dB] likewise', 0.0, 100.0),
    Param('fractional_delay', True, 'also fit each structure\'s input delay as a continuous '
          'value (0..max_delay samples)'),
    Param('validation.signals', list(SIGNALS), 'validation experiments, subset of step, '
          'square, sine', check=_signals_check),
    Param('validation.duration', 2.0, 'duration of each validation experiment [s]', 0.01,
          3600.0),
    _v('step.initial', 2.0, 'step: level before the step [V]'),
    _v('step.final', 2.5, 'step: level after the step [V]'),
    Param('step.t_step', 0.05, 'step: time of the step [s]', 0.0, 3600.0),
    _v('square.low', 2.25, 'square: low level [V]'),
    _v('square.high', 2.75, 'square: high level [V]'),
    Param('square.frequency', 2.0, 'square: frequency [Hz]', 1e-3, 1e4),
    _v('sine.offset', 2.5, 'sine: offset [V]'),
    _v('sine.amplitude', 0.375, 'sine: amplitude [V]', 0.0),
    Param('sine.frequency', 5.0, 'sine: frequency [Hz]', 1e-3, 1e4),
    Param('settle_time', 1.0, 'hold of the first input value before each experiment [s]',
          0.0, 3600.0),
    Param('max_speed', DRIVE.max_speed, 'abort beyond this |speed| [rad/s]', 0.0, 1e5),
    _v('dac_min', DRIVE.u_min, 'lowest command [V]'),
    _v('dac_max', DRIVE.u_max, 'highest command [V]'),
    Param('sample_timeout', 2.0, 'abort when no speed sample comes for this long [s]', 0.01,
          600.0),
    Param('service_timeout', 5.0, 'wait for the controller / tuner services [s]', 0.0, 60.0),
    Param('structures', list(nls.DEFAULT_STRUCTURES), 'structures to fit: families of '
          f'pmsm_identification.families ({", ".join(families.names())}), a suffix dN adds '
          'N samples of input delay (p2d1, p2z1d1.5)', check=_structures_check),
    Param('max_delay', nls.DEFAULT_MAX_DELAY, 'search input delays 0..N samples (chosen by '
          'the parsimony rule; 0: no search)', 0, 50),
    Param('parsimony_tol', 0.5, 'a larger structure must gain this many fit points', 0.0,
          100.0),
    Param('min_samples', 200, 'fewest chirp samples accepted', check=_min_samples_check),
    Param('min_input_span', 0.05, 'least peak-to-peak chirp input [V]', 0.0, 10.0),
    Param('speed_per_volt', DRIVE.speed_per_volt, 'speed output scale [rad/s per V]', 1e-6,
          1e6),
    executor_param('events', why='of the loop node; the service side runs on a '
                   'SingleThreadedExecutor'),
], check=_rate_check)
"""The node's parameters (drive values from ``pmsm_common.drive.DRIVE``)."""


def estimate_period(stamps) -> float:
    """Sample period [s] from sample stamps [s]: the mean period ``span / (n - 1)`` (exact
    for a plant on absolute deadlines, whatever its jitter) unless a gap makes it differ from
    the median difference by more than 5 %, then the median; nan if undeterminable."""
    st = np.asarray(stamps, dtype=float)
    d = np.diff(st)
    d = d[d > 0]
    if st.size < 3 or d.size == 0:
        return float('nan')
    med = float(np.median(d))
    mean = float((st[-1] - st[0]) / (st.size - 1))
    return mean if mean > 0 and abs(mean / med - 1.0) < 0.05 else med


class Abort(Exception):
    """An experiment ended early; the message is the reason."""


class _Run:
    """State shared by the speed callback and the service coroutine (under ``lock``)."""

    def __init__(self) -> None:
        self.state = 'idle'       # idle | settle | run | hold | stopped
        self.hold = 0.0           # [V] answered in settle/hold
        self.settle_stamps: list[float] = []
        self.seq: np.ndarray | None = None
        self.idx = 0
        self.y: np.ndarray | None = None
        self.stamps: np.ndarray | None = None
        self.effort: np.ndarray | None = None     # the drive's torque [N m] (NaN: none)
        self.abort: str | None = None
        self.skip = 0             # settle samples left unanswered on purpose
        # a settle that ends on the sample that completes it (settle_for of sample time) and
        # goes straight on with next_seq, then the phases of plan; each finished run's
        # (y, stamps, effort) in done (see IdentificationNode._run_plan)
        self.settle_for: float | None = None
        self.next_seq: np.ndarray | None = None
        self.plan: list[tuple[float, float, np.ndarray]] = []
        self.done: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.base_ns: int | None = None
        self.last_sample = time.monotonic()
        self.samples = 0
        self.commands = 0


def _start_run(run: _Run, seq: np.ndarray) -> None:
    """``run`` plays ``seq`` from the next sample on (under the lock)."""
    run.seq = seq
    run.idx = 0
    run.y = np.full(seq.size, np.nan)
    run.stamps = np.full(seq.size, np.nan)
    run.effort = np.full(seq.size, np.nan)
    run.state = 'run'


class IdentificationNode(Node):
    """The identification node; ``**kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, node_name: str = 'identification', loop_node: bool = False,
                 **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.params = declare_parameters(self, PARAMS, self._on_params)
        for w in rate_warnings(self.params, self.params['rate_hz']):
            self.get_logger().warning(w)
        self._lock = threading.Lock()
        self._busy = threading.Lock()
        self._run = _Run()
        self._max_speed = float(self._p('max_speed'))
        self._dac = (float(self._p('dac_min')), float(self._p('dac_max')))
        self._sample_timeout = float(self._p('sample_timeout'))
        self._loop_group = MutuallyExclusiveCallbackGroup()
        self._srv_group = ReentrantCallbackGroup()
        self._aux_group = ReentrantCallbackGroup()
        self._peer_clients: dict = {}
        self._make_clients()
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix='ident_fit')
        # the figures of the last identification, drawn after its answer (None: none yet)
        self.figures_done: concurrent.futures.Future | None = None
        # The loop (speed in, voltage_command out) lives on this node, or with
        # ``loop_node=True`` on a child node ``<name>_loop`` that ``main`` serves from its own
        # EventsExecutor, so that the per-sample path does not pay for the service side's
        # entities, timers and coroutine in the same wait set. A launcher's ``-r __node:=NAME``
        # renames every node of the process; the child's own node-local rule takes precedence
        # (rcl applies local rules first), so it keeps its name and cannot collide. It has no
        # parameters of its own, hence no parameter services.
        loop_name = f'{self.get_name()}_loop'
        self.loop = (Node(loop_name, context=self.context, namespace=self.get_namespace(),
                          cli_args=['--ros-args', '-r', f'__node:={loop_name}'],
                          start_parameter_services=False) if loop_node else self)
        self._cmd_msg = Float64()
        self.pub_cmd = tapped_publisher(self.loop, Float64, 'voltage_command', LOOP_QOS,
                                        float(self.params['rate_hz']),
                                        float(self.params['view_rate_hz']))
        self.sub_speed = self.loop.create_subscription(
            JointState, 'speed', self._on_speed, LOOP_QOS,
            callback_group=self._loop_group if self.loop is self else None)
        # the whole result (every candidate, the measured frequency response, the trusted
        # band, the error bound, the torque-limit check) as JSON, kept for late readers and
        # recorded with the run (pmsm demo's identification bag)
        self.pub_result = self.create_publisher(
            String, '~/result', QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.srv = self.create_service(Trigger, '~/identify', self._on_identify,
                                       callback_group=self._srv_group)
        self.model: dict | None = None     # the model in force (last successful run)
        self.last_summary: dict | None = None
        self.last_records: dict | None = None   # (u, y) per experiment of the last run
        self.last_outcome = ''                  # '' (none yet) | ok | the last failure
        self.diagnostics = Diagnostics(self, self._health, callback_group=self._aux_group)
        path = self.output_paths()[0]
        if path.is_file():
            try:
                self.model = modelio.load_model(path)
            except ValueError as e:
                self.get_logger().warning(f'previous model not loaded: {e}')
        self.get_logger().info(
            f'identification ready: controller={self._p("controller_node")} '
            f'tuner={self._p("tuner_node")} model_path={path}')

    def _health(self) -> tuple[int, str, dict]:
        """``/diagnostics``: ERROR while an aborted experiment holds 0 V, WARN when the last
        identification failed (the previous model stays in force), else OK."""
        state = self._run.state
        values = {'state': state, 'samples': self._run.samples,
                  'last_identification': self.last_outcome or 'none',
                  'model': (self.last_summary or {}).get('best', '') if self.last_summary
                  else ('loaded from file' if self.model is not None else 'none')}
        if state == 'stopped':
            return ERROR, 'experiment aborted: 0 V until the controller is back', values
        if self.last_outcome and self.last_outcome != 'ok':
            return WARN, f'last identification failed: {self.last_outcome}', values
        return OK, state, values

    # ----------------------------------------------------------------- parameters
    def _p(self, name: str):
        return self.params[name]

    def _on_params(self, values: dict, changed: list[str]) -> None:
        if {'chirp.f0', 'chirp.f1', 'sine.frequency', 'validation.signals'} & set(changed):
            for w in rate_warnings(values, values['rate_hz']):
                self.get_logger().warning(w)

    def output_paths(self) -> tuple[Path, Path]:
        """The model YAML and the figure folder this node writes (resolved parameters)."""
        return modelio.output_paths(self._p('model_path'), self._p('figure_dir'))

    # ----------------------------------------------------------------- loop callback
    def _on_speed(self, msg: JointState) -> None:
        """Answer each sample with exactly one command while an experiment runs."""
        with self._lock:
            run = self._run
            if run.state == 'idle':
                return
            run.last_sample = time.monotonic()
            run.samples += 1
            w = float(msg.velocity[0]) if len(msg.velocity) else float('nan')
            ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if run.base_ns is None:
                run.base_ns = ns
            stamp = (ns - run.base_ns) * 1e-9     # exact: no 1e9 s offset in a double
            u = 0.0
            if run.state == 'stopped':
                u = 0.0
            elif not math.isfinite(w) or abs(w) > self._max_speed:
                run.abort = (f'speed {w:.4g} rad/s beyond max_speed {self._max_speed:.4g} '
                             f'rad/s' if math.isfinite(w) else 'non-finite speed sample')
                run.state = 'stopped'
            elif run.state == 'settle':
                u = run.hold
                run.settle_stamps.append(stamp)
                if run.skip > 0:          # resynchronize a lockstep plant (see _run_plan)
                    run.skip -= 1
                    return
                st = run.settle_stamps
                if len(st) >= 10 and st[-1] - st[0] >= run.settle_for:
                    _start_run(run, run.next_seq)   # the next sample gets its first value
            elif run.state == 'run':
                i = run.idx
                u = float(run.seq[i])
                run.y[i] = w
                run.stamps[i] = stamp
                if len(msg.effort):
                    run.effort[i] = float(msg.effort[0])
                run.idx = i + 1
                if run.idx >= run.seq.size:
                    run.state = 'hold'
                    run.hold = u
                    run.done.append((run.y, run.stamps, run.effort))
                    if run.plan:                  # straight on: no wall-time hold between
                        hold, settle_for, seq = run.plan.pop(0)
                        run.state, run.hold, run.settle_stamps = 'settle', hold, []
                        run.settle_for, run.next_seq = settle_for, seq
            else:  # hold
                u = run.hold
            if not (self._dac[0] <= u <= self._dac[1]):
                run.abort = (f'command {u:.4g} V outside the DAC range {self._dac[0]:g}..'
                             f'{self._dac[1]:g} V')
                run.state = 'stopped'
                u = 0.0
            run.commands += 1
            m = self._cmd_msg
            m.data = u
            self.pub_cmd.publish(m)

    # ----------------------------------------------------------------- async helpers
    async def _sleep(self, seconds: float) -> None:
        fut = Future()

        def fire():
            if not fut.done():
                fut.set_result(None)

        timer = self.create_timer(seconds, fire, callback_group=self._aux_group)
        try:
            await fut
        finally:
            self.destroy_timer(timer)

    async def _call(self, client, request, timeout: float, resend: bool = False):
        """Call a service; None when it is absent or does not answer within ``timeout``.

        ``resend``: a parameter service, whose request is sent again while unanswered
        (:class:`pmsm_common.ros_runtime.ResentCall`: a new client's first answer can be
        dropped by the middleware).
        """
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() >= deadline:
                return None
            await self._sleep(0.05)
        call = ResentCall(client, request, RESEND_AFTER if resend else math.inf)
        while not call.done():
            if time.monotonic() >= deadline + timeout:
                call.cancel()
                return None
            await self._sleep(0.01)
        return call.result()

    def _client(self, srv_type, node: str, service: str):
        """The client of ``node``'s ``service``, made once and kept: a client made just
        before its call must first be discovered by the server (the identify call would
        pay that wait, and a loaded machine can lose the first answer)."""
        name = f'{node.rstrip("/")}/{service}'
        key = (srv_type, name)
        if key not in self._peer_clients:
            self._peer_clients[key] = self.create_client(srv_type, name,
                                                    callback_group=self._aux_group)
        return self._peer_clients[key]

    def _make_clients(self) -> None:
        """The clients :meth:`_identify` calls, made at start: the controller's mode (get,
        set), the tuner's model (set atomically), the plant's reset."""
        ctrl, tuner, plant = (str(self._p(k)) for k in
                              ('controller_node', 'tuner_node', 'plant_node'))
        if ctrl:
            self._client(GetParameters, ctrl, 'get_parameters')
            self._client(SetParameters, ctrl, 'set_parameters')
        if tuner:
            self._client(SetParametersAtomically, tuner, 'set_parameters_atomically')
        if plant:
            self._client(Trigger, plant, 'reset')

    async def _get_param(self, node: str, name: str, timeout: float):
        cli = self._client(GetParameters, node, 'get_parameters')
        res = await self._call(cli, GetParameters.Request(names=[name]), timeout, resend=True)
        if res is None or not res.values:
            return None
        v = res.values[0]
        return v.string_value if v.type == ParameterType.PARAMETER_STRING else None

    def _in_graph(self, node: str) -> bool:
        """Whether a node of this (relative or absolute) name is in the ROS graph now."""
        ns = self.get_namespace().rstrip('/')
        full = node if node.startswith('/') else f'{ns}/{node}'
        return any(f'{s.rstrip("/")}/{n}' == full
                   for n, s in self.get_node_names_and_namespaces())

    async def _set_params(self, node: str, values: dict, timeout: float,
                          atomic: bool = False,
                          if_in_graph: bool = False) -> tuple[bool | None, str]:
        """Set parameters on ``node``; (None, why) when absent, (ok, reason) otherwise.

        ``if_in_graph``: a node not in the graph now is absent at once (no wait for its
        service; used after the experiments, when discovery is long complete).
        """
        if if_in_graph and not self._in_graph(node):
            return None, f'{node} not present'
        msgs = []
        for k, v in values.items():
            pv = ParameterValue()
            if isinstance(v, str):
                pv.type, pv.string_value = ParameterType.PARAMETER_STRING, v
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, float(v)
            else:
                pv.type = ParameterType.PARAMETER_DOUBLE_ARRAY
                pv.double_array_value = [float(x) for x in v]
            msgs.append(ParameterMsg(name=k, value=pv))
        srv = SetParametersAtomically if atomic else SetParameters
        service = 'set_parameters_atomically' if atomic else 'set_parameters'
        cli = self._client(srv, node, service)
        res = await self._call(cli, srv.Request(parameters=msgs), timeout, resend=True)
        if res is None:
            return None, f'{node} not present'
        results = [res.result] if atomic else list(res.results)
        bad = [r.reason for r in results if not r.successful]
        return (not bad), '; '.join(bad)

    # ----------------------------------------------------------------- experiments
    def _build_inputs(self, ts: float) -> dict[str, np.ndarray]:
        return make_inputs(self.params, ts, *self._dac)

    def _first_values(self) -> dict[str, float]:
        """Each experiment's first input value (what the plant settles at; the same at any
        period), from the inputs at ``rate_hz``."""
        return {k: float(v[0]) for k, v in self._build_inputs(1.0 / self._p('rate_hz')).items()}

    def _check_abort(self) -> None:
        run = self._run
        with self._lock:
            if run.abort:
                raise Abort(run.abort)
            if time.monotonic() - run.last_sample > self._sample_timeout:
                run.state = 'stopped'
                run.abort = (f'no speed sample for {self._sample_timeout:g} s (is the plant '
                             'running?)')
                raise Abort(run.abort)

    def _limit_share(self, effort: np.ndarray):
        return limits.limited_share(effort, float(self._p('torque_limit')))

    async def _run_plan(self, phases: list[tuple[float, float, np.ndarray]], skip: int = 0
                        ) -> tuple[list, list[float]]:
        """Play ``phases`` back to back, each ``(hold, settle_time, seq)``: hold ``hold`` [V] for
        ``settle_time`` of sample time, then ``seq``. Every switch is made by the speed callback
        on the sample that completes the step before it, so on a lockstep plant each phase
        starts at the same sample whatever the wall clock does (the plant's noise and I/O
        jitter, drawn per sample, meet the same inputs in every run).

        ``skip = 1`` leaves the first sample unanswered. A lockstep plant then either waits
        its hold timeout and goes on, or consumes a command some other node sent beyond one
        per sample (e.g. a controller's watchdog before it was switched off) that would
        otherwise answer every later sample one sample early. Either way each later command
        answers the sample it was computed for. A wall-clock plant just holds its command.
        Returns each phase's ``(y, stamps, effort)`` and the first settle's stamps."""
        hold, settle_for, seq = phases[0]
        with self._lock:
            run = self._run
            run.hold, run.settle_stamps, run.skip = hold, [], skip
            run.settle_for, run.next_seq = settle_for, seq
            run.plan, run.done = list(phases[1:]), []
            first = run.settle_stamps
            run.state = 'settle'
        while True:
            self._check_abort()
            with self._lock:
                if len(run.done) >= len(phases):
                    return [(y.copy(), t.copy(), e.copy()) for y, t, e in run.done], list(first)
            await self._sleep(0.02)

    async def _experiments(self, firsts: dict[str, float], notes: list[str]
                           ) -> tuple[dict, float]:
        """Run every experiment (the chirp first, then the validation inputs) in one plan
        (:meth:`_run_plan`); returns ({name: (u, y)}, ts). The inputs are built at
        ``rate_hz``; samples whose period is off it by more than 5 % are noted and the plan is
        run again with the inputs built at the samples' period. While the drive sits at its
        torque limit in more than ``chirp.max_limited_percent`` of the chirp, the plan runs
        again at half the chirp's amplitude (``chirp.adapt``, down to ``chirp.min_amplitude``);
        :class:`Abort` with the figures when the limit cannot be avoided."""
        p = self._p
        settle_time = float(p('settle_time'))
        rate = float(p('rate_hz'))
        amp = float(p('chirp.amplitude'))
        worst = float(p('chirp.max_limited_percent'))
        with self._lock:
            self._run = _Run()          # fresh state: no abort, stamps, skip from before
        self.last_limits = {}
        names = list(firsts)
        ts, rebuilt, tried, skip = 1.0 / rate, False, [], 1
        while True:
            try:
                inputs = self._build_inputs(ts)
                inputs['chirp'] = chirp_input(self.params, ts, *self._dac, amplitude=amp)
            except ValueError as e:
                raise Abort(str(e)) from None
            done, stamps = await self._run_plan(
                [(float(inputs[n][0]), settle_time, inputs[n]) for n in names], skip)
            skip = 0
            measured = estimate_period(stamps)
            if not (math.isfinite(measured) and measured > 0):
                raise Abort('cannot determine the sample period from the speed stamps')
            if not rebuilt and abs(measured * rate - 1.0) > 0.05:
                notes.append(f'samples at {1.0 / measured:.4g} Hz, not rate_hz {rate:g} Hz: '
                             'the inputs are built at the samples\' rate')
                self.get_logger().warning(notes[-1])
                ts, rebuilt = measured, True
                continue
            res = dict(zip(names, done, strict=True))
            share = self._limit_share(res['chirp'][2])
            if share is None:
                notes.append("the drive's torque is not measured (no effort in the speed "
                             'samples): the chirp was not checked for the current limit')
                self.last_limits = {'chirp_amplitude': amp, 'torque_measured': False}
                break
            tried.append((amp, share))
            self.last_limits = {'chirp_amplitude': amp, 'torque_measured': True,
                                'chirp': share.as_dict(),
                                'tried': [{'amplitude': a, **s.as_dict()} for a, s in tried]}
            if share.percent <= worst:
                if len(tried) > 1:
                    notes.append('chirp amplitude lowered: ' + '; '.join(
                        f'{a:g} V: {s.percent:.1f} % at the torque limit' for a, s in tried))
                break
            self.get_logger().warning(f'chirp at {amp:g} V: {share.text("its samples")} '
                                      f'(more than {worst:g} %)')
            nxt = 0.5 * amp
            if not p('chirp.adapt') or nxt < float(p('chirp.min_amplitude')) - 1e-12:
                raise Abort(limits.refusal(share, tried, float(p('chirp.offset')), worst,
                                           bool(p('chirp.adapt'))))
            amp = nxt
        records = {}
        for name in names:
            y, _, eff = res[name]
            if name != 'chirp':
                share = self._limit_share(eff)
                if share is not None and share.percent > worst:
                    notes.append(f'validation {name}: {share.text("its samples")}')
            records[name] = (inputs[name], y)
            self.get_logger().info(f'experiment {name}: {y.size} samples at Ts={ts:.6g} s')
        return records, ts

    # ----------------------------------------------------------------- the service
    async def _on_identify(self, request, response):
        if not self._busy.acquire(blocking=False):
            response.success = False
            response.message = 'busy: an identification is already running'
            return response
        try:
            ok, msg = await self._identify()
        except Exception as e:  # noqa: BLE001 - the caller gets a reason, the node survives
            self.get_logger().error(traceback.format_exc())
            ok, msg = False, f'internal error: {type(e).__name__}: {e}'
        finally:
            with self._lock:
                self._run.state = 'idle'
            self._busy.release()
        response.success = ok
        response.message = msg
        self.last_outcome = 'ok' if ok else msg
        if ok:
            self.get_logger().info(f'identify: {msg}')
        else:
            self.get_logger().error(f'identify: {msg}')
        return response

    async def _identify(self) -> tuple[bool, str]:
        p = self._p
        self._max_speed = float(p('max_speed'))
        self._dac = (float(p('dac_min')), float(p('dac_max')))
        self._sample_timeout = float(p('sample_timeout'))
        timeout = float(p('service_timeout'))
        if not self._dac[0] < self._dac[1]:
            return False, f'dac_min {self._dac[0]} must be below dac_max {self._dac[1]}'
        try:
            firsts = self._first_values()
        except ValueError as e:
            return False, f'bad excitation: {e}'
        ctrl = str(p('controller_node'))
        notes = []
        mode = await self._get_param(ctrl, 'mode', timeout)
        if mode is None:
            others = self.count_publishers(self.pub_cmd.topic_name) - 1
            if others > 0:
                return False, (f'controller {ctrl} not reachable to switch off, and {others} '
                               'other publisher(s) on voltage_command: refusing to drive')
            notes.append(f'controller {ctrl} not present')
        elif mode != 'off':
            ok, why = await self._set_params(ctrl, {'mode': 'off'}, timeout)
            if not ok:
                return False, f'cannot set {ctrl} mode off: {why}'
        if p('reset_plant'):
            cli = self._client(Trigger, str(p('plant_node')), 'reset')
            res = await self._call(cli, Trigger.Request(), timeout)
            notes.append('plant reset' if res is not None and res.success
                         else 'plant reset unavailable')
        failure = None
        records, ts = {}, None
        try:
            records, ts = await self._experiments(firsts, notes)
            self.last_records = records
        except Abort as e:
            failure = f'aborted at 0 V: {e}'
        finally:
            with self._lock:
                # keep answering 0 V after an abort until the controller is back
                self._run.state = 'stopped' if failure else 'idle'
            if mode is not None and mode != 'off':
                ok, why = await self._set_params(ctrl, {'mode': mode}, timeout)
                if not ok:
                    notes.append(f'could not restore {ctrl} mode {mode}: {why}')
            with self._lock:
                self._run.state = 'idle'
        if failure:
            return False, failure + (f' ({"; ".join(notes)})' if notes else '')
        # fit in a worker thread, polling so that the executor stays responsive
        fut = self._pool.submit(self._fit_and_write, records, ts)
        while not fut.done():
            await self._sleep(0.02)
        try:
            summ, files, draw = fut.result()
        except ValueError as e:
            return False, f'identification failed: {e}'
        if draw is not None:
            # drawn after the answer, on the same worker (the next fit waits for them; a
            # node stopped meanwhile finishes them before its process exits)
            self.figures_done = self._pool.submit(draw)
        best = next(m for m in summ['models'] if m['name'] == summ['best'])
        tuner = str(p('tuner_node'))
        ok, why = await self._set_params(tuner, modelio.tuner_parameters(summ), timeout,
                                         atomic=True, if_in_graph=True)
        notes.append(f'tuner {tuner}: model set' if ok else
                     f'tuner {why}' if ok is None else f'tuner {tuner} refused: {why}')
        self.model = modelio.load_model(files['model'])
        self.last_summary = summ
        self.pub_result.publish(String(data=json.dumps(summ)))
        out = {
            'best': summ['best'],
            'num': best['num'],
            'den': best['den'],
            'delay_samples': best['delay_samples'],
            'units': best['units'],
            'ts': summ['ts'],
            'delay_s': best['delay_s'],
            'mean_fit_percent': {m['name']: m['mean_fit_percent'] for m in summ['models']},
            'frequency_check': {m['name']: m.get('frequency_check') for m in summ['models']},
            'trusted_band_rad_s': summ['measurement']['band'],
            'implied_delay_s': summ['measurement']['implied_delay_s'],
            'limits': summ.get('limits'),
            'model_path': str(files['model']),
            'figures': len(files.get('figures', [])),
            'figure_dir': str(files['figure_dir']) if files.get('figures') else None,
            'notes': notes,
            'explanation': summ['explanation'],
        }
        return True, json.dumps(out)

    def _fit_and_write(self, records: dict, ts: float) -> tuple[dict, dict, object]:
        """Fit, check, save the model; returns ``(summary, files, draw)``: ``files['figures']``
        the figures to come, ``draw`` the call that writes them (None: none), run after the
        answer (drawing them took 1.7-2.4 s, four times the fit)."""
        p = self._p
        u, y = records['chirp']
        nls.check_data(u, y, min_samples=int(p('min_samples')),
                       min_input_span=float(p('min_input_span')), what='chirp record')
        val = {k: v for k, v in records.items() if k != 'chirp'}
        frf = frequency.estimate_frf(u, y, ts, (float(p('chirp.f0')), float(p('chirp.f1'))),
                                     points=int(p('frf.points')),
                                     bandwidth=float(p('frf.bandwidth')))
        res = validation.identify(u, y, ts, val, structures=list(p('structures')),
                                  max_delay=int(p('max_delay')), tol=float(p('parsimony_tol')),
                                  min_samples=int(p('min_samples')), frf=frf,
                                  phase_tol=float(p('frf.phase_tol')),
                                  gain_tol=float(p('frf.gain_tol')),
                                  min_coherence=float(p('frf.min_coherence')),
                                  max_error=float(p('frf.max_error')),
                                  fractional=bool(p('fractional_delay')))
        summ = modelio.summary(res, float(p('speed_per_volt')),
                               limits=getattr(self, 'last_limits', None) or None)
        if summ['measurement']['band'] is None:
            raise ValueError(
                f'the chosen model {summ["best"]} agrees with the measured frequency response '
                f'nowhere (coherence >= {p("frf.min_coherence"):g} and error <= '
                f'{p("frf.max_error"):g} from the lowest frequency on): not trusted, nothing '
                'kept')
        path, fdir = self.output_paths()
        files = {'model': modelio.save_model(path, summ)}
        if not p('figures'):
            return summ, files, None
        from pmsm_identification import figures

        files['figures'] = [fdir / n for n in figures.figure_names(res)]
        files['figure_dir'] = fdir
        log = self.get_logger()

        def draw() -> list:
            try:
                out = figures.write_figures(res, records['chirp'], val, fdir)
            except (OSError, ValueError) as e:
                log.warning(f'figures not written: {e}')
                return []
            log.info(f'{len(out)} figures written to {fdir}')
            return out

        return summ, files, draw

    def destroy_node(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        if self.loop is not self:
            self.loop.destroy_node()
        super().destroy_node()


def _serve(node: IdentificationNode, executor, stop: threading.Event) -> None:
    """The loop node on ``executor`` (the ``executor`` parameter) in this thread; the service
    side (a coroutine that polls on short timers, parameter services, clients) on a
    SingleThreadedExecutor in a second thread, and the fit in a worker thread."""
    side_ex = SingleThreadedExecutor(context=node.context)
    side_ex.add_node(node)

    def serve_side() -> None:
        try:
            while not stop.is_set() and rclpy.ok(context=node.context):
                side_ex.spin_once(timeout_sec=0.1)
        except (ExternalShutdownException, rclpy.executors.ShutdownException):
            pass

    side = threading.Thread(target=serve_side, name='ident_service', daemon=True)
    side.start()
    try:
        spin(node.loop, executor, stop)
    finally:
        stop.set()
        side.join(timeout=2.0)
        side_ex.shutdown(timeout_sec=1.0)


def main(args: list[str] | None = None) -> None:
    """Entry point (the executor of the loop node is the parameter ``executor``)."""
    from pmsm_common.exits import exit_now

    exit_now(run_node(lambda: IdentificationNode(loop_node=True), 'identification',
                      args, serve=_serve))


if __name__ == '__main__':
    main()
