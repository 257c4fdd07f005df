"""Node ``daq_bridge``: the loop's topics to the real drive through a DAQ backend.

Same topics as ``sim_plant`` (no ``load_torque``, no /clock)::

    speed                 out  sensor_msgs/JointState  velocity[0] [rad/s], stamp = sample time
    voltage_command       in   std_msgs/Float64        drive setpoint [V]
    ~/applied_voltage     out  std_msgs/Float64        voltage written to the analog output [V]
    ~/status              out  diagnostic_msgs/DiagnosticStatus  message: connected |
                                                   error: ... | stopped; deadline accounting
                                                   and counters (pmsm_daq_bridge.ros_status)

The bridge is clocked by its loop at ``rate_hz`` (absolute deadlines). Each period ``n``::

    AO <- u[n] = guard(latest voltage_command)     clamp to [u_min, u_max], watchdog -> 0 V
    v  <- AI                                       drive's speed signal [V]
    publish speed[n] = v * speed_per_volt           stamp = system time of the read

The device decides how fast that can be: ``rate_hz`` beyond ``max_rate_hz`` (the drive
profile's ``timing.max_rate_hz``: the USB-6008's software-timed AO, 150 Hz) is refused with
one line (exit code 2 at start; a refused parameter set while running), unless
``allow_beyond_device_limit`` is set, which one warning line says. The AI reading is the
mean of the ``ai_oversample`` samples of a continuous hardware-timed AI task over the period
(``pmsm_daq_bridge.ai_average``: less noise and aliasing than one on-demand sample, at the
cost of ``(N - 1) / (2 N)`` of a period of delay); 0 or 1 (the default, the delay the drive
profile's timing models) reads one sample on demand. doc/plant.md says why.

A NaN/inf command is rejected (the last valid one held), an out-of-range command clamped; both
counted and logged with throttling. With no valid command for ``command_timeout`` [s] the
output goes to 0 V with a warning until commands return. A device error mid-run puts the
output to 0 V (best effort), reports the error on the log and ``~/status``, and retries to
open the device every ``reconnect_period`` [s]. On shutdown the output goes to 0 V. Without
the NI-DAQmx runtime or the device the node prints one line and exits with code 1.

Every period is accounted against the nominal schedule ``t0 + n / rate_hz``
(pmsm_common.deadline): on time, late (the device written more than ``late_tolerance`` of a
period after the deadline), overrun (the period's I/O and publish ended after the next
deadline) or skipped (no sample in that period: the loop was held up, or the device was
disconnected); ``~/status`` reports them every ``status_period`` s and on every state change,
with the bridge's own I/O time over the window since the previous report
(``pmsm_daq_bridge.io_stats``: ``read_us``, ``write_us``, ``io_us`` as last/mean/p50/p99/max,
``io_us_max_all`` since start, ``sample_to_write_us``: from the end of a read to the end of
the write of the first command received after it), the AI samples averaged per period
(min/p50/max) and the averaging's own delay ``ai_average_delay_s``. When misses begin, one
warning line says so (again only after 10 s without a miss; ``miss_episodes`` counts them).
A loop more than a period late skips to the next deadline of the schedule (no burst).

The loop thread takes the ``rt.*`` settings (pmsm_common.realtime: SCHED_FIFO priority,
locked memory, CPUs; a refusal is logged and ``~/status`` says what the thread got). Composed
with the controller in one process (``pmsm_loop --plant daq_bridge``,
pmsm_bringup.composed_loop_node), the loop hands each sample to the controller's law right
after the read (``answer``) and writes its command at the next period, as it writes the
latest ``voltage_command`` otherwise; while the controller commands (``command_owner``), the
topic's messages are not applied.
"""

from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from pmsm_common.deadline import DeadlineAccount
from pmsm_common.drive import DRIVE
from pmsm_common.exclusive import commanders_param
from pmsm_common.params import Param, ParamSet
from pmsm_common.realtime import (
    RtRequest,
    apply_logged,
    apply_threads_logged,
    rt_check,
    rt_params,
    rt_status,
    rt_threads_param,
)
from pmsm_common.ros_diagnostics import Diagnostics
from pmsm_common.ros_runtime import (
    LOOP_QOS,
    PUB_QOS,
    PublisherWatch,
    declare_parameters,
    executor_param,
    run_node,
)
from pmsm_common.ros_view_tap import tapped_publisher, view_rate_param
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from pmsm_daq_bridge.ai_average import ai_clock_rate, average_delay
from pmsm_daq_bridge.backends import (
    TERMINAL_CONFIGS,
    BackendUnavailable,
    DaqError,
    make_backend,
)
from pmsm_daq_bridge.command_guard import CLAMPED, REJECTED, CommandGuard
from pmsm_daq_bridge.io_stats import IoWindow, MissOnset
from pmsm_daq_bridge.ros_status import (
    ERROR,
    OK,
    STATUS_QOS,
    WARN,
    speed_subscribers,
    status_message,
    status_parts,
)
from pmsm_daq_bridge.sim_plant_node import set_timer_slack_ns

BACKENDS = ('nidaqmx', 'fake')
_CONV = DRIVE.converters
_TIMING = DRIVE.timing


def _device(max_rate_hz: float) -> str:
    """The device a limit belongs to (the profile's, unless the limit was given otherwise)."""
    if max_rate_hz == _TIMING.max_rate_hz:
        return f'{_TIMING.device}, drive profile {DRIVE.name!r}'
    return 'max_rate_hz as given'


def beyond_limit(v) -> bool:
    """The loop rate exceeds what the device supports."""
    return v['rate_hz'] > v['max_rate_hz']


def _check(v) -> str | None:
    if not v['u_min'] < v['u_max']:
        return f"u_min ({v['u_min']}) must be < u_max ({v['u_max']})"
    if beyond_limit(v) and not v['allow_beyond_device_limit']:
        return (f"rate_hz {v['rate_hz']:g} Hz is beyond the device limit max_rate_hz "
                f"{v['max_rate_hz']:g} Hz ({_device(v['max_rate_hz'])}); "
                'allow_beyond_device_limit:=true runs it anyway')
    n, clock = v['ai_oversample'], ai_clock_rate(v['ai_oversample'], v['rate_hz'])
    if clock > v['ai_max_rate_hz']:
        return (f"ai_oversample {n} at {v['rate_hz']:g} Hz needs an AI clock of {clock:g} "
                f"S/s, beyond ai_max_rate_hz {v['ai_max_rate_hz']:g} S/s: at most "
                f"{int(v['ai_max_rate_hz'] // v['rate_hz'])} samples per period")
    return rt_check(v)


PARAMS = ParamSet([
    Param('backend', 'nidaqmx', 'nidaqmx (NI USB-6008) or fake (tests)', read_only=True,
          choices=BACKENDS),
    Param('device', 'Dev1', 'NI-DAQmx device name', read_only=True),
    Param('ao_channel', 'ao0', 'analog output to the drive setpoint', read_only=True),
    Param('ai_channel', 'ai0', 'analog input from the drive speed output', read_only=True),
    Param('ai_terminal', 'differential', 'AI terminal configuration', read_only=True,
          choices=TERMINAL_CONFIGS),
    Param('ai_min', _CONV.ai_min, 'AI range low [V]', _CONV.ai_min, _CONV.ai_max,
          read_only=True),
    Param('ai_max', _CONV.ai_max, 'AI range high [V]', _CONV.ai_min, _CONV.ai_max,
          read_only=True),
    Param('u_min', DRIVE.u_min, 'lowest command = AO range low [V]', DRIVE.u_min, DRIVE.u_max,
          read_only=True),
    Param('u_max', DRIVE.u_max, 'highest command = AO range high [V]', DRIVE.u_min,
          DRIVE.u_max, read_only=True),
    Param('max_speed', DRIVE.max_speed, 'clamp of the reported speed [rad/s]', 1e-3, 1e5,
          read_only=True),
    Param('rate_hz', DRIVE.rate_hz, "loop rate [Hz] (default the drive profile's)",
          1.0, 2e4, read_only=True),
    view_rate_param(),
    Param('max_rate_hz', _TIMING.max_rate_hz, "highest loop rate the device supports [Hz] "
          "(the drive profile's timing)", 1.0, 1e6, read_only=True),
    Param('allow_beyond_device_limit', False, 'run a rate_hz beyond max_rate_hz anyway '
          '(logged as such)'),
    Param('ai_oversample', 1, 'AI samples averaged per period from a continuous '
          'hardware-timed AI task (adds (N - 1) / (2 N) of a period of delay); 0 or 1 = one '
          'on-demand sample', 0, 1000, read_only=True),
    Param('ai_max_rate_hz', _TIMING.ai_max_rate_hz, "highest AI sample clock of the device "
          "[S/s] (the drive profile's timing)", 1.0, 1e9, read_only=True),
    Param('speed_per_volt', DRIVE.speed_per_volt, 'speed signal scaling [rad/s per V]', 1e-3,
          1e4, read_only=True),
    Param('command_timeout', 0.2, 'watchdog: no command for this long -> 0 V [s]', 1e-3, 60.0),
    Param('reconnect_period', 1.0, 'wait between reconnect attempts [s]', 0.01, 60.0),
    executor_param('events'),
    Param('late_tolerance', 0.5, 'a period whose device write starts more than this fraction '
          'of a period after its deadline is late', 0.0, 0.99, read_only=True),
    Param('status_period', 1.0, '~/status every this many seconds [s]', 0.01, 3600.0,
          read_only=True),
    Param('fake.fail_after', -1, 'fake backend: operations before errors, -1 never', -1,
          2**31 - 1, read_only=True),
    Param('fake.fail_for', 3, 'fake backend: consecutive failing operations', 0, 10**6,
          read_only=True),
    Param('fake.noise_std', 0.0, 'fake backend: noise on each AI sample [V]', 0.0, 1.0,
          read_only=True),
    Param('fake.read_delay', 0.0, 'fake backend: each read takes at least this long [s]', 0.0,
          10.0, read_only=True),
    Param('fake.ripple_amplitude', 0.0, 'fake backend: sinusoid on the speed signal [V]', 0.0,
          10.0, read_only=True),
    Param('fake.ripple_hz', 0.0, 'fake backend: its frequency [Hz]', 0.0, 1e5, read_only=True),
    Param('fake.seed', 0, 'fake backend: noise seed', 0, 2**31 - 1, read_only=True),
    commanders_param(),
    *rt_params(),
    rt_threads_param('loop', 'loop thread'),
], check=_check)
"""The node's parameters (ranges and scaling: the drive profile, ``pmsm_common.drive``)."""


class DaqBridgeNode(Node):
    """Bridge to the drive through a DAQ backend (see the module docstring).

    Parameters
    ----------
    node_name : str
    backend : DaqBackend, optional
        Use this backend object instead of building one from the ``backend`` parameter
        (tests).
    start : bool
        Start the sampling loop thread (tests may drive :meth:`tick` themselves).
    answer : callable, optional
        ``answer(stamp [s], speed [rad/s]) -> u or None``: the composed controller, called in
        the loop right after each sample is published; its command is written at the next
        period (None: wait for ``voltage_command`` as usual).
    command_owner : callable, optional
        ``command_owner() -> bool``: while True the commands come through
        :meth:`take_command` only, and ``voltage_command`` messages are not applied.
    **kwargs
        Forwarded to :class:`rclpy.node.Node`.

    Raises
    ------
    BackendUnavailable
        The backend cannot run here (e.g. no NI-DAQmx runtime or no such device).
    """

    def __init__(self, node_name: str = 'daq_bridge', backend=None, start: bool = True,
                 answer=None, command_owner=None, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._ready = False
        self._answer = answer
        self._command_owner = command_owner
        self.rt_report = None
        self.rt_threads: int | None = None   # threads set by rt.threads process
        self._lock = threading.RLock()
        self.params = declare_parameters(self, PARAMS, self._apply)
        p = self.params
        self.rt_request = RtRequest.from_values(p)
        self.rate_hz = p['rate_hz']
        self.period_ns = int(round(1e9 / self.rate_hz))
        self.speed_per_volt = p['speed_per_volt']
        self.max_speed = p['max_speed']
        self.reconnect_period = p['reconnect_period']
        self.guard = CommandGuard(p['u_min'], p['u_max'], p['command_timeout'])
        self.ai_oversample = max(p['ai_oversample'], 1)
        if backend is None:
            name = p['backend']
            if name == 'fake':
                backend = make_backend('fake', ts=self.period_ns * 1e-9,
                                       fail_after=p['fake.fail_after'],
                                       fail_for=p['fake.fail_for'],
                                       ai_oversample=self.ai_oversample,
                                       noise_std=p['fake.noise_std'],
                                       read_delay=p['fake.read_delay'],
                                       ripple_amplitude=p['fake.ripple_amplitude'],
                                       ripple_hz=p['fake.ripple_hz'], seed=p['fake.seed'])
            else:
                backend = make_backend('nidaqmx', device=p['device'],
                                       ao_channel=p['ao_channel'], ai_channel=p['ai_channel'],
                                       ai_terminal=p['ai_terminal'], ai_min=p['ai_min'],
                                       ai_max=p['ai_max'], ao_min=p['u_min'],
                                       ao_max=p['u_max'], rate_hz=self.rate_hz,
                                       ai_oversample=self.ai_oversample)
        self.backend = backend
        self.ai_oversample = max(int(getattr(backend, 'ai_oversample', 1)), 1)
        self.ai_average_delay = average_delay(self.ai_oversample, self.period_ns * 1e-9)
        self.io = IoWindow()
        self.miss_onset = MissOnset()
        self._last_read_end: int | None = None   # monotonic ns of the latest sample
        self._command_since_read = False
        self.connected = False
        self.device_errors = 0
        self.reconnects = 0
        self.samples_published = 0
        self.deadlines = DeadlineAccount(self.period_ns,
                                         int(p['late_tolerance'] * self.period_ns))
        self._missed_reported = 0
        self._state = 'starting'
        self.applied = 0.0
        self._next_reconnect = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

        rates = (self.rate_hz, float(p['view_rate_hz']))
        self.pub_speed = tapped_publisher(self, JointState, 'speed', PUB_QOS, *rates)
        self.pub_applied = tapped_publisher(self, Float64, '~/applied_voltage', PUB_QOS, *rates)
        self.pub_status = self.create_publisher(DiagnosticStatus, '~/status', STATUS_QOS)
        self._last_status: DiagnosticStatus | None = None
        self.diagnostics = Diagnostics(self, lambda: status_parts(self._last_status))
        self.sub_cmd = self.create_subscription(Float64, 'voltage_command', self._on_command,
                                                LOOP_QOS)
        self.watch = PublisherWatch(self, 'voltage_command', p['commanders'],
                                    self._on_commanders)
        self._msg = JointState()
        self._msg.name = ['motor']
        self._msg.position = [0.0]
        self._msg.velocity = [0.0]

        # The first open decides whether this backend can run here at all.
        try:
            self.backend.open()
        except BackendUnavailable:
            raise
        except DaqError as e:
            raise BackendUnavailable(f'cannot open the DAQ device: {e}') from None
        self.connected = True
        self.guard.reset(time.monotonic())
        self._status('connected')
        self._ready = True
        ai = (f'AI mean of {self.ai_oversample} samples per period (clock '
              f'{ai_clock_rate(self.ai_oversample, self.rate_hz):g} S/s, '
              f'{self.ai_average_delay * 1e3:.3g} ms of delay)' if self.ai_oversample > 1
              else 'AI one on-demand sample per period')
        self.get_logger().info(
            f"daq_bridge: backend={p['backend']} rate={self.rate_hz:g} Hz "
            f"(device limit {p['max_rate_hz']:g} Hz) "
            f"u=[{self.guard.u_min:g}, {self.guard.u_max:g}] V "
            f'speed_per_volt={self.speed_per_volt:.6g} rad/s/V; {ai}')
        if beyond_limit(p):
            self.get_logger().warn(
                f"rate_hz {self.rate_hz:g} Hz is beyond the device limit {p['max_rate_hz']:g} "
                f"Hz ({_device(p['max_rate_hz'])}): running anyway "
                '(allow_beyond_device_limit); expect late and skipped periods')
        self.rt_threads = apply_threads_logged(self.rt_request, self.get_logger(),
                                               p['rt.threads'])
        self.create_timer(p['status_period'], lambda: self._status())
        if start:
            self.start_loop()

    def start_loop(self) -> None:
        """Start the sampling loop thread."""
        self._thread = threading.Thread(target=self._loop, name='daq_bridge_loop',
                                        daemon=True)
        self._thread.start()

    # ----------------------------------------------------------------- parameters
    def _apply(self, values: dict, changed: list[str]) -> None:
        """Take accepted parameter changes (validated by ``PARAMS``) into the running loop."""
        if not self._ready:
            return
        with self._lock:
            if 'command_timeout' in changed:
                self.guard.command_timeout = float(values['command_timeout'])
            if 'reconnect_period' in changed:
                self.reconnect_period = float(values['reconnect_period'])

    # ----------------------------------------------------------------- topics
    def _status(self, state: str | None = None) -> None:
        """Publish ``~/status``; ``state`` (connected | error: ... | stopped) when it changes."""
        with self._lock:
            if state is not None:
                self._state = state
            stats = self.deadlines.stats(time.monotonic_ns())
            c = self.guard.counters
            counters = {'rate_hz': self.rate_hz, 'max_rate_hz': self.params['max_rate_hz'],
                        'beyond_device_limit': beyond_limit(self.params),
                        'samples': self.samples_published,
                        'commands_accepted': c.accepted, 'commands_clamped': c.clamped,
                        'commands_rejected': c.rejected, 'watchdog_events': c.stale_events,
                        'watchdog_zero': self.guard.stale, 'device_errors': self.device_errors,
                        'reconnects': self.reconnects, 'applied_voltage': self.applied,
                        'foreign_commanders': self.watch.check.status(),
                        'commander_conflicts': self.watch.check.conflicts,
                        'ai_oversample': self.ai_oversample,
                        'ai_clock_hz': ai_clock_rate(self.ai_oversample, self.rate_hz),
                        'ai_average_delay_s': self.ai_average_delay,
                        'loop': 'composed' if self._answer is not None else 'thread'}
            counters.update(rt_status(self.rt_report, self.rt_threads))
            if self.deadlines.running:
                counters['schedule_origin_unix_ns'] = (
                    self.deadlines.t0 + time.time_ns() - time.monotonic_ns())
            counters['misses'] = self.deadlines.take_misses_text()
            counters['misses_dropped'] = self.deadlines.misses_dropped
            state = self._state
            missed = stats.missed
            if state.startswith('error'):
                level = ERROR
            elif (missed > self._missed_reported or self.guard.stale
                  or self.guard.blocked is not None):
                level = WARN
            else:
                level = OK
            self._missed_reported = missed
            began = self.miss_onset.update(missed, time.monotonic())
            counters['miss_episodes'] = self.miss_onset.episodes
            # the window's copy under the lock, its statistics after it (the loop thread
            # waits on this lock each period)
            io_window = self.io.take()
        counters.update(io_window.summary())
        counters['speed_subscribers'] = speed_subscribers(self.pub_speed)
        if began:
            self.get_logger().warn(
                f'deadline misses began: {missed} of {stats.periods} periods missed '
                f'(late {stats.late}, overruns {stats.overruns}, skipped {stats.skipped}; '
                f"worst I/O {counters['io_us_max_all']:.0f} us against a period of "
                f'{self.period_ns * 1e-3:.0f} us); counted on ~/status, said again only after '
                f'{self.miss_onset.quiet_s:g} s without a miss')
        self._last_status = status_message(self.get_fully_qualified_name(), state, level,
                                           stats, counters)
        self.pub_status.publish(self._last_status)

    def _on_commanders(self, conflict: bool, line: str) -> None:
        # A foreign voltage_command publisher: 0 V until it is gone, then a fresh command.
        with self._lock:
            if conflict:
                self.guard.block(line)
            else:
                self.guard.unblock(time.monotonic())
        if conflict and self.watch.check.named:
            self.get_logger().error(line + ': applying 0 V until it is gone')
        else:
            self.get_logger().info(line + (': applying 0 V' if conflict
                                           else ': commands accepted again'))
        self._status()

    def _owned(self) -> bool:
        return self._command_owner is not None and bool(self._command_owner())

    def take_command(self, u: float) -> None:
        """A command [V] handed over directly (the composed loop's controller), checked and
        clamped like a ``voltage_command`` message; written at the next period."""
        self._submit(u)

    def _on_command(self, msg: Float64) -> None:
        if self._owned():
            return
        self._submit(msg.data)

    def _submit(self, u: float) -> None:
        with self._lock:
            res = self.guard.submit(u, time.monotonic())
            if res != REJECTED:
                self._command_since_read = True
        if res == REJECTED:
            self.get_logger().warn(
                f'non-finite voltage_command rejected ({self.guard.counters.rejected} so far); '
                f'holding {self.guard.last:g} V', throttle_duration_sec=1.0)
        elif res == CLAMPED:
            self.get_logger().warn(
                f'voltage_command {u:g} V outside [{self.guard.u_min:g}, '
                f'{self.guard.u_max:g}] clamped ({self.guard.counters.clamped} so far)',
                throttle_duration_sec=1.0)

    # ----------------------------------------------------------------- the loop
    def tick(self) -> bool:
        """One period: write the command, read the speed, publish (or try to reconnect).

        Returns True when a sample was published."""
        now = time.monotonic()
        with self._lock:
            if not self.connected:
                if now < self._next_reconnect:
                    return False
                try:
                    self.backend.open()
                except (DaqError, BackendUnavailable) as e:
                    self._next_reconnect = now + self.reconnect_period
                    self.get_logger().warn(f'reconnect failed: {e}', throttle_duration_sec=5.0)
                    return False
                self.connected = True
                self.reconnects += 1
                self.guard.touch(now)
                self._status('connected')
                self.get_logger().info(f'device reconnected ({self.reconnects})')
            u, event = self.guard.output(now)
            if event == 'stale':
                self.get_logger().warn(
                    f'no valid voltage_command for {self.guard.command_timeout:g} s: '
                    f'applying {self.guard.safe:g} V until commands return')
            elif event == 'resumed':
                self.get_logger().info('voltage_command resumed')
            try:
                t0 = time.monotonic_ns()
                self.backend.write_voltage(u)
                t1 = time.monotonic_ns()
                self.applied = u
                v = self.backend.read_speed_volts()
                t2 = time.monotonic_ns()
            except DaqError as e:
                self._device_error(e, now)
                return False
            stamp = time.time_ns()
            answer = (t1 - self._last_read_end
                      if self._command_since_read and self._last_read_end is not None else None)
            self.io.record(t2 - t1, t1 - t0, t2 - t0, getattr(self.backend, 'ai_samples', 1),
                           answer)
            self._last_read_end = t2
            self._command_since_read = False
        speed = min(max(v * self.speed_per_volt, -self.max_speed), self.max_speed)
        m = self._msg
        m.header.stamp.sec = stamp // 1_000_000_000
        m.header.stamp.nanosec = stamp % 1_000_000_000
        m.velocity = [float(speed)]
        self.pub_speed.publish(m)
        self.pub_applied.publish(Float64(data=float(self.applied)))
        self.samples_published += 1
        if self._answer is not None:
            st = m.header.stamp        # as a subscriber reads it
            u = self._answer(st.sec + 1e-9 * st.nanosec, m.velocity[0])
            if u is not None:
                self.take_command(u)
        return True

    def _device_error(self, e: Exception, now: float) -> None:
        self.device_errors += 1
        self.connected = False
        self._last_read_end = None
        self._next_reconnect = now + self.reconnect_period
        self.get_logger().error(f'device error: {e}; output to 0 V, reconnecting every '
                                f'{self.reconnect_period:g} s')
        try:
            self.backend.write_voltage(self.guard.safe)
        except Exception:  # noqa: BLE001 - the device may be gone: closing is best effort
            pass
        try:
            self.backend.close()
        except Exception:  # noqa: BLE001
            pass
        self.applied = self.guard.safe
        self.pub_applied.publish(Float64(data=float(self.applied)))
        self._status(f'error: {e}')

    def _loop(self) -> None:
        set_timer_slack_ns(1)
        self.rt_report = apply_logged(self.rt_request, self.get_logger())
        period = self.period_ns
        deadline = time.monotonic_ns()
        with self._lock:
            self.deadlines.start(deadline + period)
        while not self._stop.is_set():
            deadline += period
            now = time.monotonic_ns()
            if deadline > now:
                time.sleep((deadline - now) * 1e-9)
            elif now - deadline > period:
                # more than a period late: the periods in between are skipped (counted by the
                # deadline accounting); keep the phase of the schedule, no burst
                deadline += (now - deadline) // period * period
            if self._stop.is_set() or not self.context.ok():
                break
            try:
                start = time.monotonic_ns()
                if self.tick():
                    with self._lock:
                        self.deadlines.record(start, time.monotonic_ns())
            except Exception as e:  # noqa: BLE001 - keep the loop alive; report and go on
                if not self.context.ok():
                    break
                self.get_logger().error(f'sample failed: {e!r}', throttle_duration_sec=1.0)

    # ----------------------------------------------------------------- shutdown
    def stop(self) -> None:
        """Stop the loop, put the output to 0 V and close the device."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with self._lock:
            if self.connected:
                try:
                    self.backend.write_voltage(self.guard.safe)
                except Exception as e:  # noqa: BLE001 - report, still close
                    self.get_logger().error(f'could not write 0 V at shutdown: {e}')
            try:
                self.backend.close()
            except Exception:  # noqa: BLE001
                pass
            self.connected = False
            self.applied = self.guard.safe
            if self.context.ok():
                self.pub_applied.publish(Float64(data=float(self.applied)))
                self._status('stopped')
        c = self.guard.counters
        s = self.deadlines.stats(time.monotonic_ns())
        self.get_logger().info(
            f'stopped: 0 V out; samples={self.samples_published} accepted={c.accepted} '
            f'clamped={c.clamped} rejected={c.rejected} stale={c.stale_events} '
            f'device_errors={self.device_errors} reconnects={self.reconnects} '
            f'periods={s.periods} on_time={s.on_time} late={s.late} overruns={s.overruns} '
            f'skipped={s.skipped}')

    def destroy_node(self) -> None:
        if not self._stop.is_set():
            self.stop()
        super().destroy_node()


def main(args=None) -> None:
    from pmsm_common.exits import exit_now

    exit_now(run_node(DaqBridgeNode, 'daq_bridge', args,
                      startup_errors=(BackendUnavailable,)))


if __name__ == '__main__':
    main()
