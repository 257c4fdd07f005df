"""Node ``fstpid_controller``: ROS glue around the speed controller of pmsm_controller.

Subscribes ``speed`` (sensor_msgs/JointState, velocity[0] rad/s, header.stamp = sample time)
and ``speed_reference`` (std_msgs/Float64, rad/s); answers every speed sample with exactly one
``voltage_command`` (std_msgs/Float64, V), immediately, from the subscription callback (no
timer of its own). Mode ``off`` publishes nothing, so another node may drive the plant; while
off the node tracks the ``voltage_command`` others publish, so re-enabling starts from it.

Everything done with a sample (dt from the stamps and its guard, NaN hold and counting, the
stale watchdog's 0 V and the bumpless return, tracking while off, the overflow guard, reset)
is :class:`~pmsm_controller.speed_controller.SpeedController`'s, the same code the replay
check runs on recorded runs. Under ``use_sim_time`` (a lockstep plant) the watchdog measures
simulated time, so a paused plant never makes the controller stale. With a lockstep plant
(``lockstep`` true, or ``use_sim_time``) a hold publishes no 0 V of its own: the plant takes
every command for the answer to its pending sample, so the hold's 0 V answers the samples.
Samples stamped on a simulated clock (more than SIM_CLOCK_GAP from this machine's system
time: a lockstep plant's stamps count from 0) are taken the same way without either
parameter: the wall-clock watchdog leaves them alone and a hold publishes nothing (a lockstep
run that stalled past ``stale_timeout`` on a loaded machine got the watchdog's 0 V as the
answer to its pending sample, and the law's stale reset, and no longer replayed).

Parameters: :data:`PARAMS` (the controller's settings of
:data:`pmsm_controller.speed_controller.SETTINGS`, ``state_decimation`` and ``executor``),
declared and validated with :func:`pmsm_common.ros_runtime.declare_parameters`: a set is
validated as a whole in the on-set callback and applied after it succeeded, in one go (the
next sample sees all of it).

``~/state`` (std_msgs/Float64MultiArray, one row, field names comma-separated in
``layout.dim[0].label``): see STATE_FIELDS. Published every ``state_decimation`` samples and
immediately when a new reference arrives. ``latency_us`` is the time from entering the speed
callback to the return of the command ``publish()`` for the last sample; ``latency_us_p50`` and
``latency_us_p99`` are taken over the last LATENCY_WINDOW samples. ``reference_t`` is the stamp
of the last sample handled when the reference in force arrived (NaN: before the first sample
since start or reset): every row says from which sample on the reference holds, so a recording
that lost the row published with the reference still places it
(``pmsm_bags.recorded_run.anchor_references``).

``~/reset`` (std_srvs/Trigger): law state at rest (integral 0 unless ``reset_keeps_integral``,
no history, last output 0 V).
"""

from __future__ import annotations

import array
import math
import sys
import threading
import time

import numpy as np
from pmsm_common.exclusive import plants_param
from pmsm_common.params import Param, ParamSet
from pmsm_common.quantile import percentiles
from pmsm_common.realtime import (
    RtRequest,
    apply_process_logged,
    log_realtime,
    rt_check,
    rt_params,
    rt_threads_param,
)
from pmsm_common.ros_diagnostics import OK, WARN, Diagnostics
from pmsm_common.ros_runtime import (
    LOOP_QOS,
    PUB_QOS,
    PublisherWatch,
    declare_parameters,
    executor_param,
    run_node,
)
from pmsm_common.ros_view_tap import tapped_publisher, view_rate_param
from pmsm_common.watchdog import Watchdog
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

from pmsm_controller.speed_controller import SETTINGS, SpeedController, check_settings

STATE_FIELDS = ('t', 'reference', 'speed', 'error', 'p', 'i', 'd', 'kp_eff', 'ki_eff',
                'kd_eff', 'u', 'saturated', 'stale', 'mode', 'kp1', 'ki1', 'kd1', 'derror',
                'status', 'dt', 'latency_us', 'bad_speed', 'bad_reference', 'dt_guarded',
                'latency_us_p50', 'latency_us_p99', 'measured_rate_hz', 'reference_t')
LATENCY_WINDOW = 1000   # samples over which latency_us_p50 / _p99 are taken
LATENCY_REFRESH = 100   # samples between two computations of latency_us_p50 / _p99
WATCHDOG_PERIOD = 0.005   # s, how often the stale watchdog looks
SIM_CLOCK_GAP = 86400.0   # s: a sample stamped farther than this from the system time is on a
                          # simulated clock (a lockstep plant's stamps start at 0)


def _check(values) -> str | None:
    return check_settings(values) or rt_check(values)


PARAMS = ParamSet([
    *SETTINGS,
    Param('state_decimation', 10, 'publish ~/state every N speed samples', lo=1, hi=100000),
    view_rate_param(),
    Param('lockstep', False, 'the plant waits for the answer to each sample (a lockstep '
          'plant): a hold (a publisher of speed not allowed or not known yet) answers the '
          'samples with 0 V and publishes no command of its own (it would be taken for a '
          'pending answer)', read_only=True),
    executor_param(),
    plants_param(),
    *rt_params('stale watchdog thread'),
    rt_threads_param('watchdog', 'stale watchdog thread'),
], check=_check)
"""The node's parameters (config/fstpid_controller.yaml holds their defaults)."""
LOGGED = tuple(p.name for p in SETTINGS)
"""Every change of these (the law's settings: gains, mode, limits, filters) is logged."""


class FstpidController(Node):
    """The controller node; ``**kwargs`` go to :class:`rclpy.node.Node`.

    ``composed=True`` (a composed process, ``pmsm_bringup.composed_loop_node``): no ``speed``
    subscription; the loop thread hands each sample to :meth:`answer` and applies the command
    it returns. Every command the node publishes (answers, the watchdog's and a hold's 0 V) is
    also given to ``command_sink(u)``. Callbacks and :meth:`answer` are serialized by a lock.
    """

    def __init__(self, node_name: str = 'fstpid_controller', composed: bool = False,
                 command_sink=None, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.ctl: SpeedController | None = None
        self.composed = bool(composed)
        self._sink = command_sink
        self._lock = threading.Lock()
        self._values = declare_parameters(self, PARAMS, self._apply, log=LOGGED)
        self.ctl = SpeedController(self._values, on_event=self._on_event)
        t0 = time.perf_counter()
        self.ctl.warm_up()
        self.get_logger().debug(f'law loaded in {time.perf_counter() - t0:.3f} s')
        # The stale watchdog runs on the node's clock: wall (monotonic) time, or simulated time
        # under use_sim_time (a lockstep plant): a paused or waiting plant stops /clock, so it
        # never makes the controller stale, and no unsolicited 0 V answers a pending sample.
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        # a lockstep plant takes every command for the answer to its pending sample (under
        # use_sim_time the plant is lockstep too)
        self._lockstep_set = self._sim_time or bool(self._values['lockstep'])
        self._sim_stamps = False        # the last sample was stamped on a simulated clock
        self._decimation = int(self._values['state_decimation'])
        self.latency_us = math.nan
        self._rx = (math.nan, math.nan)     # the last sample: (stamp, system time received)
        self._lat = np.full(LATENCY_WINDOW, np.nan)
        self.pub_cmd = tapped_publisher(self, Float64, 'voltage_command', PUB_QOS,
                                        float(self._values['rate_hz']),
                                        float(self._values['view_rate_hz']))
        self.pub_state = self.create_publisher(Float64MultiArray, '~/state', PUB_QOS)
        # one message, its layout set once: a row is ~30 floats copied in (the loop's thread
        # publishes it; building a message per row cost more than the law)
        self._state_msg = Float64MultiArray()
        self._state_msg.layout.dim = [MultiArrayDimension(
            label=','.join(STATE_FIELDS), size=len(STATE_FIELDS), stride=len(STATE_FIELDS))]
        self._lat_stats = (math.nan, math.nan)
        self._lat_at = -LATENCY_REFRESH
        if not self.composed:
            self.create_subscription(JointState, 'speed', self._on_speed, LOOP_QOS)
        self.create_subscription(Float64, 'speed_reference', self._on_reference, LOOP_QOS)
        self._track_sub = None
        self._sync_tracking()
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.watch = PublisherWatch(self, 'speed', self._values['plants'], self._on_plants)
        self.diagnostics = Diagnostics(self, self._health)
        # checked every 5 ms: 0 V at most 5 ms (plus scheduling) after stale_timeout. On the
        # wall clock on a thread of its own (pmsm_common.watchdog: not behind the executor's
        # queue) with the rt.* settings; under simulated time on a timer of that clock, in
        # the executor with the samples, so a lockstep run stays deterministic.
        self._rt = RtRequest.from_values(self._values)
        self._watchdog_thread = None
        if self._sim_time:
            self.create_timer(WATCHDOG_PERIOD, self._watchdog)
        else:
            self._watchdog_thread = Watchdog(
                WATCHDOG_PERIOD, self._watchdog, 'stale_watchdog',
                rt=None if self._rt.default else self._rt, on_error=self._watchdog_failed,
                on_ready=self._watchdog_ready).start()
            if self._values['rt.threads'] == 'process' and not self.composed:
                self._rt_process()
        v = self._values
        self.get_logger().info(
            f'fstpid_controller ready: mode={v["mode"]} kp={v["kp"]} ki={v["ki"]} '
            f'kd={v["kd"]} rules={self.ctl.tables.path}')

    # -- parameters ----------------------------------------------------------------------
    def _apply(self, values: dict, changed: list[str]) -> None:
        # Validated as a whole by PARAMS (the on-set callback); applied here, in one go.
        if self.ctl is None:
            return
        with self._lock:
            self.ctl.configure(values)
            self._decimation = int(values['state_decimation'])
        self._sync_tracking()

    def _sync_tracking(self) -> None:
        # Listen to voltage_command only while off (then it is someone else's); in pid/fstpid
        # the only publisher is this node and receiving its own 1 kHz commands would be waste.
        off = not self.ctl.active
        if off and self._track_sub is None:
            self._track_sub = self.create_subscription(Float64, 'voltage_command',
                                                       self._on_foreign_command, LOOP_QOS)
        elif not off and self._track_sub is not None:
            self.destroy_subscription(self._track_sub)
            self._track_sub = None

    def _on_event(self, kind: str, text: str) -> None:
        # One call site per kind: each is throttled on its own.
        log = self.get_logger()
        if kind == 'bad_speed':
            log.warn(text, throttle_duration_sec=1.0)
        elif kind == 'overflow':
            log.warn(text, throttle_duration_sec=1.0)
        elif kind == 'bad_reference':
            log.warn(text, throttle_duration_sec=1.0)
        elif kind in ('stale', 'rate_mismatch'):
            log.warn(text)
        else:
            log.info(text)

    # -- loop ----------------------------------------------------------------------------
    def _on_reference(self, msg: Float64) -> None:
        with self._lock:
            if self.ctl.on_reference(msg.data):
                self._publish_state()

    def _on_foreign_command(self, msg: Float64) -> None:
        with self._lock:
            self.ctl.on_foreign_command(msg.data)

    def _on_speed(self, msg: JointState) -> None:
        t0 = time.perf_counter_ns()
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        y = float(msg.velocity[0]) if len(msg.velocity) > 0 else math.nan
        self._answer(t0, stamp, y)

    def answer(self, stamp: float, speed: float) -> float | None:
        """One sample handed over directly (composed loop): the command [V] to apply, or None
        in mode off. The command is published on ``voltage_command`` as well."""
        return self._answer(time.perf_counter_ns(), stamp, speed)

    @property
    def _lockstep(self) -> bool:
        """The plant waits for each answer: set (``lockstep``, ``use_sim_time``) or seen from
        the samples' stamps (a simulated clock)."""
        return self._lockstep_set or self._sim_stamps

    def _answer(self, t0: int, stamp: float, y: float) -> float | None:
        with self._lock:
            ctl = self.ctl
            rx = time.time()
            self._rx = (stamp, rx)
            self._sim_stamps = abs(stamp - rx) > SIM_CLOCK_GAP
            u = ctl.on_sample(stamp, y, self._now())
            if u is not None:
                self.pub_cmd.publish(Float64(data=u))
            self.latency_us = (time.perf_counter_ns() - t0) * 1e-3
            n = ctl.samples
            self._lat[n % LATENCY_WINDOW] = self.latency_us
            if n % self._decimation == 0:
                self._publish_state()
        return u

    def _command(self, u: float) -> None:
        """Publish a command the node makes of itself (watchdog, hold) and hand it over."""
        self.pub_cmd.publish(Float64(data=u))
        if self._sink is not None:
            self._sink(u)

    def _now(self) -> float:
        """Watchdog time [s]: the ROS clock under use_sim_time, else monotonic wall time."""
        if self._sim_time:
            return self.get_clock().now().nanoseconds * 1e-9
        return time.monotonic()

    def _rt_process(self) -> None:
        """The rt settings on every thread of the process (``rt.threads: process``): with the
        watchdog's alone, the last sample before a plant died reached the law up to 45 ms
        late on a loaded machine (the middleware's receive thread and the executor at
        SCHED_OTHER), and the 0 V came that much after the timeout (doc/realtime.md)."""
        apply_process_logged(self._rt, self.get_logger())

    def _watchdog_ready(self, report) -> None:
        log_realtime(self.get_logger(), self._rt, report, 'stale watchdog thread')

    def _watchdog_failed(self, exc: BaseException) -> None:
        if self.context.ok():
            self.get_logger().error(f'stale watchdog: {exc!r}', throttle_duration_sec=1.0)

    def destroy_node(self) -> None:
        wd = getattr(self, '_watchdog_thread', None)
        if wd is not None:
            wd.stop()           # no watchdog check runs on a destroyed node
        super().destroy_node()

    def _watchdog(self) -> None:
        if not self.context.ok():
            return
        with self._lock:
            now = self._now()
            # samples on a simulated clock (a lockstep plant) stop when the plant waits or
            # pauses: wall time says nothing about them (under use_sim_time this timer runs
            # on that clock)
            if (self._sim_stamps and not self._sim_time) or not self.ctl.overdue(now):
                return
            late = self.ctl.overdue_by(now)
            stamp, rx = self._rx
            u = self.ctl.on_timeout()
            self._publish_state()
        if u is not None:
            self._command(u)
        # where the time of a late reaction went: the check after the deadline (this thread
        # waited for the CPU or the GIL), or the last sample's way in (the executor waited)
        lag = rx - stamp
        way = (f'; the last sample reached the controller {lag * 1e3:.1f} ms after its stamp'
               if abs(lag) < 60.0 else '')
        self.get_logger().info(f'stale watchdog: checked {late * 1e3:.1f} ms after the '
                               f'deadline{way}')

    def _on_plants(self, conflict: bool, line: str) -> None:
        # A second publisher of speed: its samples cannot be told from the plant's, so the
        # controller is stale (0 V) until it is gone.
        log = self.get_logger()
        # on the wall clock the 0 V goes out now; with a lockstep plant every sample is
        # answered with 0 V while held, and an unsolicited command would be taken for the
        # answer to a pending sample (a hold at start-up, before the plant's node name is
        # known, made every later answer one sample late)
        what = 'samples answered with 0 V' if self._lockstep else 'stale, 0 V'
        if conflict:
            if self.watch.check.named:
                log.error(f'{line}: {what} until it is gone')
            else:
                log.info(f'{line}: {what}')
            with self._lock:
                u = self.ctl.hold(line, publish=not self._lockstep)
            if u is not None and not self._lockstep:
                self._command(u)
        else:
            with self._lock:
                stale = self.ctl.stale
                self.ctl.release()
            log.info(line + (': leaving the stale state on the next sample' if stale
                             else ': no sample was held'))
        # no ~/state row here: rows belong to samples (a lockstep trace keys them by stamp)

    def _health(self) -> tuple[int, str, dict]:
        """``/diagnostics``: WARN while stale (the watchdog's 0 V) or held (a foreign
        ``speed`` publisher), or when the samples come at another rate than ``rate_hz``."""
        c, v = self.ctl, self._values
        what = [c.mode]
        if c.held is not None:
            what.append(f'held: {c.held}')
        elif c.stale:
            what.append('stale: 0 V')
        if c.rate_mismatch:
            what.append(f'samples at {c.measured_rate_hz:.4g} Hz, not {v["rate_hz"]:g} Hz')
        level = WARN if (c.stale or c.held is not None or c.rate_mismatch) else OK
        p50, p99 = self._lat_stats
        return level, ', '.join(what), {
            'mode': c.mode, 'stale': c.stale, 'held': c.held or '',
            **{n: v[n] for n in ('kp', 'ki', 'kd', 'ke', 'kde') if n in v},
            'samples': c.samples, 'bad_speed': c.bad_speed,
            'bad_reference': c.bad_reference, 'dt_guarded': c.dt_guarded,
            'reference': c.reference, 'output': c.output, 'rate_hz': v['rate_hz'],
            'measured_rate_hz': c.measured_rate_hz, 'latency_us_p50': p50,
            'latency_us_p99': p99}

    def _on_reset(self, request, response):
        keep = bool(self._values['reset_keeps_integral'])
        with self._lock:
            self.ctl.reset(keep_integral=keep)
        response.success = True
        response.message = ('law state reset: ' + ('integral kept' if keep else 'integral 0')
                            + ', no history, last output 0 V')
        return response

    def _latency_stats(self) -> tuple[float, float]:
        """(p50, p99) of the latencies of the last LATENCY_WINDOW samples, computed again
        every LATENCY_REFRESH samples (a percentile per row cost as much as the law); in the
        composed loop this runs in the loop thread: with np.percentile that sample's answer
        took about 0.57 ms against 0.17 ms, and it was 77 of the 122 missed periods of a
        120 s composed_fifo run."""
        n = self.ctl.samples
        if n - self._lat_at >= LATENCY_REFRESH or n < self._lat_at:
            self._lat_at = n
            lat = self._lat[np.isfinite(self._lat)]
            if lat.size:
                p50, p99 = percentiles(lat, (50.0, 99.0))
                self._lat_stats = (float(p50), float(p99))
        return self._lat_stats

    def _publish_state(self) -> None:
        c = self.ctl
        t = c.last_terms
        row = [c.last_stamp, c.reference, c.last_speed, t.error, t.p, t.i, t.d, t.kp_eff,
               t.ki_eff, t.kd_eff, 0.0 if c.stale else t.u, t.saturated, float(c.stale),
               float(c.mode_code), t.kp1, t.ki1, t.kd1, t.derror, t.status, c.last_dt,
               self.latency_us, float(c.bad_speed), float(c.bad_reference),
               float(c.dt_guarded), *self._latency_stats(), c.measured_rate_hz,
               c.reference_t]
        msg = self._state_msg
        msg.data = array.array('d', row)
        self.pub_state.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Entry point (``ros2 run pmsm_controller fstpid_controller``); the executor is the
    read-only parameter ``executor`` (events | single). Exits with run_node's code, without
    the interpreter's teardown (:func:`pmsm_common.exits.exit_now`)."""
    from pmsm_common.exits import exit_now

    # A bad rules file (RulesError) is a ValueError: one line on stderr, exit code 2.
    exit_now(run_node(FstpidController, 'fstpid_controller', args))


if __name__ == '__main__':
    sys.exit(main())
