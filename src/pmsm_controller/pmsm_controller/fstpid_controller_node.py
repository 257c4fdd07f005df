"""Node ``fstpid_controller``: the PID / FSTOPID speed law of :mod:`pmsm_controller.law`.

Subscribes ``speed`` (sensor_msgs/JointState, velocity[0] rad/s, header.stamp = sample time)
and ``speed_reference`` (std_msgs/Float64, rad/s); answers every speed sample with exactly one
``voltage_command`` (std_msgs/Float64, V), immediately, from the subscription callback (no
timer of its own). Mode ``off`` publishes nothing, so another node may drive the plant; while
off the node tracks the ``voltage_command`` others publish, so re-enabling starts from it.

Sampling period: ``dt_k = stamp_k - stamp_{k-1}`` (so wall and lockstep/sim time both work);
``1 / rate_hz`` for the first sample, and whenever the difference is <= 0 or above ``max_dt``
(counted in ``dt_guarded``).

Bad input: a NaN/inf speed or reference is ignored and counted; the speed sample is still
answered, with the held last command. No valid speed for ``stale_timeout`` [s] -> one 0 V
command and the stale flag; when valid samples return the law restarts bumplessly from 0 V.
Under ``use_sim_time`` (a lockstep plant) the watchdog measures simulated time, so a paused plant
never makes the controller stale.

``~/state`` (std_msgs/Float64MultiArray, one row, field names comma-separated in
``layout.dim[0].label``): see STATE_FIELDS. Published every ``state_decimation`` samples and
immediately when a new reference arrives. ``latency_us`` is the time from entering the speed
callback to the return of the command ``publish()`` for the last sample; ``latency_us_p50`` and
``latency_us_p99`` are taken over the last LATENCY_WINDOW samples.

``~/reset`` (std_srvs/Trigger): law state at rest (integral 0, no history, last output 0 V).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time

import numpy as np
import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

from pmsm_controller import law
from pmsm_controller.rules import RulesError, load_rules

STATE_FIELDS = ('t', 'reference', 'speed', 'error', 'p', 'i', 'd', 'kp_eff', 'ki_eff',
                'kd_eff', 'u', 'saturated', 'stale', 'mode', 'kp1', 'ki1', 'kd1', 'derror',
                'status', 'dt', 'latency_us', 'bad_speed', 'bad_reference', 'dt_guarded',
                'latency_us_p50', 'latency_us_p99')
LATENCY_WINDOW = 1000   # samples over which latency_us_p50 / _p99 are taken
DAC_RANGE = (0.0, 5.0)   # V, NI USB-6008 analog output
LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE)
# Publishers of the loop topics keep a longer history than subscribers take: a reliable
# reader that falls behind for a moment (the recorder on a loaded machine, while a lockstep
# loop runs flat out) is served from the writer's history instead of losing samples. The
# loop's own subscriptions stay at depth 10, so a late controller never works off a backlog.
PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE)
GAIN_MAX = 1.0e4


def _float_desc(text: str, lo: float, hi: float, read_only: bool = False) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=text, read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)])


class FstpidController(Node):
    """The controller node; ``**kwargs`` go to :class:`rclpy.node.Node`."""

    PARAMS = {
        # name: (default, descriptor)
        'kp': (0.05, _float_desc('proportional gain Kp [V s/rad]', 0.0, GAIN_MAX)),
        'ki': (1.0, _float_desc('integral gain Ki [V/rad]', 0.0, GAIN_MAX)),
        'kd': (0.0, _float_desc('derivative gain Kd [V s^2/rad]', 0.0, GAIN_MAX)),
        'mode': ('pid', ParameterDescriptor(description='control law: off | pid | fstpid')),
        'ke': (law.DEFAULTS['ke'], _float_desc('fuzzy error normalizing gain Ke [s/rad]',
                                               1e-9, 1e6)),
        'kde': (law.DEFAULTS['kde'], _float_desc(
            'fuzzy error-rate normalizing gain Kde [s^2/rad]', 1e-12, 1e6)),
        'd_filter_tau': (law.DEFAULTS['d_filter_tau'], _float_desc(
            'derivative filter time constant Tf [s] (0: unfiltered)', 0.0, 10.0)),
        'derivative_on': ('measurement', ParameterDescriptor(
            description='derivative on: measurement (no kick on reference steps) | error')),
        'anti_windup': ('back_calculation', ParameterDescriptor(
            description='anti-windup: back_calculation | conditional_integration | none')),
        'tracking_tau': (law.DEFAULTS['tracking_tau'], _float_desc(
            'back-calculation tracking time constant Tt [s]', 1e-6, 100.0)),
        'stale_timeout': (0.1, _float_desc(
            'no valid speed sample for this long [s] -> 0 V and the stale flag', 1e-3, 60.0)),
        'rate_hz': (1000.0, _float_desc(
            'nominal sample rate [Hz]: dt of the first sample and of guarded gaps', 1.0,
            1.0e5)),
        'max_dt': (0.05, _float_desc(
            'a stamp difference above this [s] is a gap: use 1/rate_hz instead', 1e-5, 10.0)),
        'state_decimation': (10, ParameterDescriptor(
            description='publish ~/state every N speed samples',
            integer_range=[IntegerRange(from_value=1, to_value=100000, step=1)])),
        'u_min': (DAC_RANGE[0], _float_desc('output clamp, low [V] (DAC range 0..5 V)',
                                            DAC_RANGE[0], DAC_RANGE[1], read_only=True)),
        'u_max': (DAC_RANGE[1], _float_desc('output clamp, high [V] (DAC range 0..5 V)',
                                            DAC_RANGE[0], DAC_RANGE[1], read_only=True)),
        'rules_file': ('', ParameterDescriptor(
            description='fuzzy rules YAML ("" = packaged default)', read_only=True)),
    }
    LAW_KEYS = ('kp', 'ki', 'kd', 'ke', 'kde', 'd_filter_tau', 'tracking_tau', 'u_min',
                'u_max')

    def __init__(self, node_name: str = 'fstpid_controller', **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._values: dict = {}
        self.add_on_set_parameters_callback(self._on_set)
        for name, (default, desc) in self.PARAMS.items():
            self._values[name] = self.declare_parameter(name, default, desc).value
        self.tables = load_rules(self._values['rules_file'] or None)
        self.params, self.opts = self._build(self._values)
        self.state = law.init_state(1)
        self._state_before = self.state[0].copy()
        self.terms = np.full((1, law.NT), np.nan)
        self._r = np.zeros(1)
        self._y = np.zeros(1)
        self._dt = np.zeros(1)
        self._h, self._xs, self._res = law.make_scratch()
        self._warm_up()
        self.reference = 0.0
        self.last_stamp: float | None = None
        # The stale watchdog runs on the node's clock: wall (monotonic) time, or simulated time
        # under use_sim_time (a lockstep plant): a paused or waiting plant stops /clock, so it
        # never makes the controller stale, and no unsolicited 0 V answers a pending sample.
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self.last_valid_mono = self._now()
        self.stale = False
        self.resume = False
        self.count = 0
        self.bad_speed = 0
        self.bad_reference = 0
        self.dt_guarded = 0
        self.last_dt = math.nan
        self.last_speed = math.nan
        self.last_t = math.nan
        self.latency_us = math.nan
        self._lat = np.full(LATENCY_WINDOW, np.nan)
        self.pub_cmd = self.create_publisher(Float64, 'voltage_command', PUB_QOS)
        self.pub_state = self.create_publisher(Float64MultiArray, '~/state', PUB_QOS)
        self.create_subscription(JointState, 'speed', self._on_speed, LOOP_QOS)
        self.create_subscription(Float64, 'speed_reference', self._on_reference, LOOP_QOS)
        self._track_sub = None
        self._sync_tracking()
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_timer(0.02, self._watchdog)
        self.get_logger().info(
            f'fstpid_controller ready: mode={self._values["mode"]} kp={self._values["kp"]} '
            f'ki={self._values["ki"]} kd={self._values["kd"]} rules={self.tables.path}')

    def _warm_up(self) -> None:
        # Load (or compile) the jitted law now, not inside the first speed callback.
        t0 = time.perf_counter()
        st, tm = law.init_state(1), np.empty((1, law.NT))
        fz = law.pack_options('fstpid')
        law.step_one(self.params[0], fz[0], self.tables.in_mf, self.tables.out_mf,
                     self.tables.rules, 1.0, 0.0, 1e-3, st[0], tm[0], self._h, self._xs,
                     self._res)
        law.step_kernel(self.params, fz, self.tables.in_mf, self.tables.out_mf,
                        self.tables.rules, self._r, self._y, self._dt + 1e-3, st, tm)
        self.get_logger().debug(f'law loaded in {time.perf_counter() - t0:.3f} s')

    # -- parameters ----------------------------------------------------------------------
    @staticmethod
    def _build(v: dict) -> tuple[np.ndarray, np.ndarray]:
        p = law.pack_params(v['kp'], v['ki'], v['kd'], u_min=v['u_min'], u_max=v['u_max'],
                            d_filter_tau=v['d_filter_tau'], tracking_tau=v['tracking_tau'],
                            ke=v['ke'], kde=v['kde'])
        o = law.pack_options(v['mode'], v['derivative_on'], v['anti_windup'])
        return p, o

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        new = dict(self._values)
        for prm in params:
            if prm.name not in self.PARAMS:
                continue
            default = self.PARAMS[prm.name][0]
            val = prm.value
            if isinstance(default, float) and isinstance(val, int) and not isinstance(val, bool):
                val = float(val)
            if type(val) is not type(default):
                return SetParametersResult(
                    successful=False,
                    reason=f'{prm.name}: need {type(default).__name__}, got {val!r}')
            if isinstance(val, float) and not math.isfinite(val):
                return SetParametersResult(successful=False,
                                           reason=f'{prm.name}: must be finite, got {val}')
            new[prm.name] = val
        for k in ('kp', 'ki', 'kd'):
            if new.get(k, 0.0) < 0.0:
                return SetParametersResult(successful=False,
                                           reason=f'{k}: negative gain {new[k]} refused')
        for k in ('u_min', 'u_max'):
            if k in new and not DAC_RANGE[0] <= new[k] <= DAC_RANGE[1]:
                return SetParametersResult(
                    successful=False,
                    reason=f'{k}={new[k]} V is outside the DAC range {DAC_RANGE[0]}..'
                           f'{DAC_RANGE[1]} V')
        if 'mode' in new and new['mode'] not in law.MODES:
            return SetParametersResult(
                successful=False,
                reason=f'mode: unknown {new["mode"]!r} (one of {", ".join(law.MODES)})')
        if len(new) < len(self.PARAMS):   # still declaring: validate what we have
            return SetParametersResult(successful=True)
        try:
            p, o = self._build(new)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        # All accepted together: swap in one go (the next sample sees all of them).
        self._values = new
        if hasattr(self, 'params'):
            self.params, self.opts = p, o
            self._sync_tracking()
        return SetParametersResult(successful=True)

    def _sync_tracking(self) -> None:
        # Listen to voltage_command only while off (then it is someone else's); in pid/fstpid
        # the only publisher is this node and receiving its own 1 kHz commands would be waste.
        off = self.opts[0, law.O_MODE] == law.MODE_OFF
        if off and self._track_sub is None:
            self._track_sub = self.create_subscription(Float64, 'voltage_command',
                                                       self._on_foreign_command, LOOP_QOS)
        elif not off and self._track_sub is not None:
            self.destroy_subscription(self._track_sub)
            self._track_sub = None

    # -- loop ----------------------------------------------------------------------------
    def _on_reference(self, msg: Float64) -> None:
        if not math.isfinite(msg.data):
            self.bad_reference += 1
            self.get_logger().warn(f'non-finite speed_reference ignored ({self.bad_reference})',
                                   throttle_duration_sec=1.0)
            return
        self.reference = float(msg.data)
        self._publish_state()

    def _on_foreign_command(self, msg: Float64) -> None:
        # Only while off: another node drives the plant; remember its command for a bumpless
        # start. (In pid/fstpid the only publisher is this node.)
        if self.opts[0, law.O_MODE] == law.MODE_OFF and math.isfinite(msg.data):
            self.state[0, law.S_U] = min(max(msg.data, self.params[0, law.P_UMIN]),
                                         self.params[0, law.P_UMAX])

    def _on_speed(self, msg: JointState) -> None:
        t0 = time.perf_counter_ns()
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        y = float(msg.velocity[0]) if len(msg.velocity) > 0 else math.nan
        nominal = 1.0 / self._values['rate_hz']
        mode = int(self.opts[0, law.O_MODE])
        self.count += 1
        if not math.isfinite(y):
            self.bad_speed += 1
            self.get_logger().warn(f'non-finite speed sample ignored ({self.bad_speed})',
                                   throttle_duration_sec=1.0)
            u = 0.0 if self.stale else float(self.state[0, law.S_U])
            self.last_speed = y
        else:
            if self.last_stamp is None:
                dt = nominal
            else:
                dt = stamp - self.last_stamp
                if not (0.0 < dt <= self._values['max_dt']):
                    dt = nominal
                    self.dt_guarded += 1
            self.last_stamp = stamp
            self.last_valid_mono = self._now()
            self.last_dt, self.last_speed, self.last_t = dt, y, stamp
            self._r[0], self._y[0], self._dt[0] = self.reference, y, dt
            if self.stale or self.resume:
                # Back from stale: restart the derivative history on this sample and continue
                # bumplessly from the 0 V that was applied.
                off = self.opts.copy()
                off[0, law.O_MODE] = law.MODE_OFF
                law.step_kernel(self.params, off, self.tables.in_mf, self.tables.out_mf,
                                self.tables.rules, self._r, self._y, self._dt, self.state,
                                self.terms)
                self.stale = False
                self.resume = False
                self.get_logger().info('speed samples back: leaving stale state')
            self._state_before[:] = self.state[0]
            u = law.step_one(self.params[0], self.opts[0], self.tables.in_mf,
                             self.tables.out_mf, self.tables.rules, self.reference, y, dt,
                             self.state[0], self.terms[0], self._h, self._xs, self._res)
            if not math.isfinite(u):
                # A finite but absurd sample (e.g. 1e308 rad/s) overflows the law: keep the
                # state it had, count the sample as bad and hold the last command.
                self.state[0] = self._state_before
                self.bad_speed += 1
                self.get_logger().warn(f'speed sample {y:g} rad/s overflows the law: ignored '
                                       f'({self.bad_speed})', throttle_duration_sec=1.0)
                u = float(self.state[0, law.S_U])
        if mode != law.MODE_OFF:
            self.pub_cmd.publish(Float64(data=float(u)))
        self.latency_us = (time.perf_counter_ns() - t0) * 1e-3
        self._lat[self.count % LATENCY_WINDOW] = self.latency_us
        if self.count % self._values['state_decimation'] == 0:
            self._publish_state()

    def _now(self) -> float:
        """Watchdog time [s]: the ROS clock under use_sim_time, else monotonic wall time."""
        if self._sim_time:
            return self.get_clock().now().nanoseconds * 1e-9
        return time.monotonic()

    def _watchdog(self) -> None:
        if self.stale or self.last_stamp is None and self.count == 0:
            return
        if self._now() - self.last_valid_mono > self._values['stale_timeout']:
            self.stale = True
            self.state[0, law.S_U] = 0.0
            self.state[0, law.S_DF] = 0.0
            self.state[0, law.S_EF] = 0.0
            if self.opts[0, law.O_MODE] != law.MODE_OFF:
                self.pub_cmd.publish(Float64(data=0.0))
            self.get_logger().warn(
                f'no valid speed sample for {self._values["stale_timeout"]} s: 0 V, stale')
            self._publish_state()

    def _on_reset(self, request, response):
        self.state = law.init_state(1)
        self.last_stamp = None
        self.resume = False
        response.success = True
        response.message = 'law state reset: integral 0, no history, last output 0 V'
        return response

    def _latency_stats(self) -> tuple[float, float]:
        lat = self._lat[np.isfinite(self._lat)]
        if lat.size == 0:
            return math.nan, math.nan
        p50, p99 = np.percentile(lat, (50.0, 99.0))
        return float(p50), float(p99)

    def _publish_state(self) -> None:
        t = self.terms[0]
        row = [self.last_t, self.reference, self.last_speed, t[law.T_E], t[law.T_P],
               t[law.T_I], t[law.T_D], t[law.T_KP], t[law.T_KI], t[law.T_KD],
               0.0 if self.stale else t[law.T_U], t[law.T_SAT], float(self.stale),
               float(self.opts[0, law.O_MODE]), t[law.T_KP1], t[law.T_KI1], t[law.T_KD1],
               t[law.T_DE], t[law.T_STATUS], self.last_dt, self.latency_us,
               float(self.bad_speed), float(self.bad_reference), float(self.dt_guarded),
               *self._latency_stats()]
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=','.join(STATE_FIELDS),
                                              size=len(STATE_FIELDS), stride=len(STATE_FIELDS))]
        msg.data = [float(x) for x in row]
        self.pub_state.publish(msg)


def _executor(kind: str):
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def main(args: list[str] | None = None) -> int:
    """Entry point; ``--executor events|single`` (default events) picks the executor."""
    argv = list(sys.argv if args is None else args)
    kind = 'events'
    if '--executor' in argv:
        i = argv.index('--executor')
        kind = argv[i + 1] if i + 1 < len(argv) else ''
        del argv[i:i + 2]
        if kind not in ('events', 'single'):
            print(f'fstpid_controller: --executor must be events or single, got {kind!r}',
                  file=sys.stderr)
            return 2
    # Own SIGINT/SIGTERM handling: the spin ends within 0.1 s with the context still valid,
    # so no callback runs on a context that rclpy's default handler already shut down.
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def request_stop(signum, frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    node = None
    try:
        try:
            node = FstpidController()
        except (RulesError, ValueError,
                rclpy.exceptions.InvalidParameterValueException) as exc:
            print(f'fstpid_controller: {exc}', file=sys.stderr)
            return 2
        ex = _executor(kind)
        ex.add_node(node)
        while rclpy.ok() and not stop.is_set():
            ex.spin_once(timeout_sec=0.1)
        ex.remove_node(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
