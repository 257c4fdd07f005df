"""Node ``sim_plant``: the simulated drive, the clock of the loop.

Topics (relative names)::

    speed                 out  sensor_msgs/JointState  velocity[0] [rad/s], stamp = sample time;
                                                   effort[0] the motor's torque [N m] (model
                                                   physical; empty with model lti)
    voltage_command       in   std_msgs/Float64        drive command [V]
    load_torque           in   std_msgs/Float64        load [N m]
    ~/applied_voltage     out  std_msgs/Float64        voltage after clamp and watchdog [V]
    ~/applied_load        out  std_msgs/Float64        load torque now in effect [N m] (on change)
    ~/status              out  diagnostic_msgs/DiagnosticStatus  state, deadline accounting,
                                                   counters (pmsm_daq_bridge.ros_status)
    /clock                out  rosgraph_msgs/Clock     lockstep only: sample time
    ~/reset               srv  std_srvs/Trigger        state at rest, sample time 0, 0 V

One period of the plant (parameter ``model``, fixed at start; its batch-1 float path,
bit-identical to the array path): the command ``u[n]`` that answers sample ``n`` is held over
``[n Ts, (n+1) Ts)``. ``model: lti`` (default, ``pmsm_daq_bridge.plant``) is the ``num/den``
model with the load referred to its input::

    x[n+1] = Ad x[n] + Bd (DAC(u[n]) - g_L T_L[n]),    speed[n] = ADC(Cd x[n] + noise) spv

With an I/O delay (``io_delay`` [s], ``io_jitter`` [s], defaults: the drive profile's
``timing``) the command answering sample ``n`` reaches the model's input at ``n Ts + d_n``,
``d_n = io_delay + io_jitter (2 r_n - 1)`` with ``r_n`` uniform from a generator seeded with
``io_seed`` (one draw per period, in sample order): within the period the input switches from
the command in effect to the new one at that offset (``pmsm_daq_bridge.io_delay``; a delay
beyond a period shifts by whole periods plus the fraction). ``~/applied_voltage`` is the
command as written (after the DAC); it acts from its arrival on.

``model: physical`` (``pmsm_daq_bridge.physical``) is the PMSM with the drive's current and
speed loops, friction, the load torque on the shaft and the analog speed output, parameters
from ``physical_drive`` (a YAML path; '' = the packaged ``physical_drive.yaml``); ``num``,
``den`` and ``load_gain`` do not apply to it. ``load_inertia_scale`` multiplies its load
inertia, also while it runs (a load that changes: the drift watch's tests, doc/drift.md).

Clocks (parameter ``clock``, fixed at start):

* ``wall``: sample ``n`` is published at the ``n``-th deadline ``t0 + n Ts`` (an rclpy timer,
  or with ``wall_loop: thread`` a thread sleeping to absolute monotonic deadlines); the
  command applied over the next period is the last one received before that deadline (a late
  answer acts one period later, as on the real drive; the modelled I/O delay comes on top of
  that). The stamp is the system time when the
  sample is taken. Every period is accounted against the nominal schedule (the timer's phase,
  or the thread's deadlines; pmsm_common.deadline): on time, late (the sample taken more than
  ``late_tolerance`` of a period after its deadline), overrun (the period's work ended after
  the next deadline) or skipped (no sample in that period: a missed deadline), reported on
  ``~/status`` every ``status_period`` s and in the shutdown line, with the period's own work
  time (``write_us``: the model step under the command, ``read_us``: the sample and its
  publication, ``io_us``: both; last/mean/p50/p99/max over the report window, ``io_us_max_all``
  since start; pmsm_daq_bridge.io_stats). One warning line says when misses begin (again only
  after 10 s without one; ``miss_episodes`` counts them). A paused plant owes no periods; the
  schedule restarts when it resumes.
* ``lockstep``: sample ``n`` (stamp ``n Ts`` of simulated time, also published on /clock) is
  published, then the plant waits for the ``voltage_command`` answering it and advances one
  period at once; after ``hold_timeout`` [s] of wall time without an answer it applies the last
  command and advances. With the long default (1 s) no answer of a running controller is ever
  overtaken on a loaded machine, so two runs of the same inputs give the same samples. Sample
  0 waits until a ``speed`` subscriber and a ``voltage_command`` publisher are matched, every
  speed subscriber of the graph is matched and every process publishing ``voltage_command``
  has its speed subscriber in the graph (when ``wait_for_peers``), so the first sample reaches
  the controller and the first answer is not lost to discovery, whether the plant starts
  running or paused (then the resume waits). The first sample of every later run (a resume,
  a reset) waits, at most ``hold_timeout``, until every speed subscriber of the graph is
  matched (a recorder started for the run). A ``voltage_command``
  publisher whose node is not named yet stops sample time instead of putting 0 V on the
  samples discovery's timing picks (see ``_answer``; doc/safety.md).

Safety: a load_torque that is non-finite or beyond +-MAX_LOAD (1000 N m) is rejected (the
last one stays in effect); a NaN/inf command is rejected and the last valid one held; a
command outside ``[u_min, u_max]`` is clamped; both are counted and logged (throttled). With
no valid command for ``command_timeout`` (wall time in ``wall``, sample time in ``lockstep``)
the plant applies 0 V and warns, until commands return. On shutdown the applied voltage goes
to 0 V. ``paused`` stops the plant before it publishes the next sample (the state is frozen);
``pause_at`` [s of sample time] sets ``paused`` by itself when the next sample time reaches it
(one-shot: it returns to -1).
"""

from __future__ import annotations

import ctypes
import math
import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from pmsm_common.deadline import DeadlineAccount
from pmsm_common.drive import DRIVE
from pmsm_common.exclusive import Endpoint, commanders_param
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
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from pmsm_daq_bridge.command_guard import CLAMPED, REJECTED, CommandGuard
from pmsm_daq_bridge.daq_profile import CONVERTERS
from pmsm_daq_bridge.io_delay import CommandDelay
from pmsm_daq_bridge.io_stats import IoWindow, MissOnset
from pmsm_daq_bridge.physical import PhysicalPlant, load_physical_drive
from pmsm_daq_bridge.plant import Plant, derived_load_gain
from pmsm_daq_bridge.ros_status import (
    OK,
    STATUS_QOS,
    WARN,
    speed_subscribers,
    status_message,
    status_parts,
)

CLOCKS = ('wall', 'lockstep')
MODELS = ('lti', 'physical')
WALL_LOOPS = ('thread', 'timer')
MAX_LOAD = 1.0e3    # N m: far beyond any load of this drive; keeps the plant state finite
# Chosen by measurement (bench/bench_plant.py, doc/plant.md): on this 2-core machine the
# EventsExecutor with an rclpy timer (itself on absolute deadlines: rcl advances the next call
# time by whole periods) held 1 kHz with the fewest late periods, ahead of a Python thread
# sleeping to absolute deadlines, which contends with the executor thread for the GIL.
DEFAULT_EXECUTOR = 'events'
DEFAULT_WALL_LOOP = 'timer'
ACK_EVERY = 100     # external lockstep loop: wait for the readers' acks every this many samples
                    # (the readers stay within 2 ACK_EVERY of the 1000-sample writer history;
                    # acks come with the profile's 50 ms heartbeats, pmsm_common.dds)
ACK_TIMEOUT = Duration(seconds=1.0)
_CONV = DRIVE.converters


def _load_gain_check(v: float) -> str | None:
    return 'must be >= 0, or -1 for the default' if v < 0 and v != -1.0 else None


def _limits_check(v) -> str | None:
    if not v['u_min'] < v['u_max']:
        return f"u_min ({v['u_min']}) must be < u_max ({v['u_max']})"
    if v['io_jitter'] > v['io_delay']:
        return f"io_jitter ({v['io_jitter']:g} s) must not exceed io_delay ({v['io_delay']:g} s)"
    return rt_check(v)


PARAMS = ParamSet([
    Param('clock', 'wall', 'wall (real time) or lockstep (deterministic)', read_only=True,
          choices=CLOCKS),
    Param('rate_hz', DRIVE.rate_hz, 'loop rate [Hz]', 1.0, 20000.0, read_only=True),
    view_rate_param(),
    Param('model', 'lti', 'lti (the num/den model) or physical (PMSM and drive loops)',
          read_only=True, choices=MODELS),
    Param('physical_drive', '', "model physical: its parameter YAML ('' = the packaged "
          'physical_drive.yaml)', read_only=True),
    Param('load_inertia_scale', 1.0, "model physical: the load's inertia (j_load of "
          'physical_drive) times this, settable while it runs: a load that changes', 0.01,
          100.0),
    Param('num', list(DRIVE.model.num), 'model numerator, V -> speed-V', read_only=True),
    Param('den', list(DRIVE.model.den), 'model denominator', read_only=True),
    Param('speed_per_volt', DRIVE.speed_per_volt, 'speed signal scaling [rad/s per V]',
          1e-3, 1e4, read_only=True),
    Param('u_min', DRIVE.u_min, 'lowest drive command [V] (DAC range)', -10.0, 10.0,
          read_only=True),
    Param('u_max', DRIVE.u_max, 'highest drive command [V] (DAC range)', -10.0, 10.0,
          read_only=True),
    Param('max_speed', DRIVE.max_speed, 'clamp of the reported speed [rad/s] (ADC range)',
          1e-3, 1e5, read_only=True),
    Param('dac_quantization', True, f'{_CONV.ao_bits}-bit DAC quantization of the command',
          read_only=True),
    Param('adc_quantization', True, f'{_CONV.ai_bits}-bit ADC quantization of the speed',
          read_only=True),
    Param('load_gain', -1.0, 'load torque to input voltage [V/(N m)]; -1 = derived from the '
          'model and Table 3', -1.0, 100.0, check=_load_gain_check),
    Param('noise_std', 0.0, 'measurement noise std [speed-V]', 0.0, 1.0),
    Param('seed', 0, 'noise seed', 0, 2**31 - 1, read_only=True),
    Param('io_delay', DRIVE.timing.io_delay_s, 'I/O delay: sample to its command at the '
          "model's input [s] (the drive profile's)", 0.0, 1.0, read_only=True),
    Param('io_jitter', DRIVE.timing.io_jitter_s, 'uniform spread (half-width) of the I/O '
          "delay [s], <= io_delay (the drive profile's)", 0.0, 1.0, read_only=True),
    Param('io_seed', 0, 'seed of the I/O jitter', 0, 2**31 - 1, read_only=True),
    Param('command_timeout', 0.1, 'watchdog: no command for this long -> 0 V [s] (sample '
          'time in lockstep)', 1e-3, 60.0),
    Param('hold_timeout', 1.0, 'lockstep: wall time to wait for the answer before applying '
          'the last command [s]', 1e-3, 60.0),
    Param('wait_for_peers', True, 'lockstep: hold sample 0 until a speed subscriber and a '
          'command publisher match (and every command publisher is a known commander whose '
          'process subscribes to speed)'),
    Param('paused', False, 'stop before publishing the next sample'),
    Param('pause_at', -1.0, 'set paused when the next sample time reaches this [s]; -1 = off '
          '(one-shot)', -1.0, 1e9),
    executor_param(DEFAULT_EXECUTOR),
    Param('wall_loop', DEFAULT_WALL_LOOP, 'wall clock: thread (absolute deadlines) or timer '
          '(rclpy timer)', read_only=True, choices=WALL_LOOPS),
    Param('late_tolerance', 0.5, 'wall clock: a sample taken more than this fraction of a '
          'period after its deadline is late', 0.0, 0.99, read_only=True),
    Param('status_period', 1.0, '~/status every this many seconds [s]', 0.01, 3600.0,
          read_only=True),
    commanders_param(),
    *rt_params(),
    rt_threads_param('loop', 'loop thread'),
], check=_limits_check)
"""The node's parameters (defaults: the drive profile, ``pmsm_common.drive.DRIVE``)."""


def set_timer_slack_ns(ns: int = 1) -> bool:
    """Shrink this thread's timer slack (Linux) so sleeps to a deadline wake on time."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(29, ctypes.c_ulong(ns), 0, 0, 0) == 0  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        return False


class SimPlantNode(Node):
    """Simulated PMSM drive publishing ``speed`` once per period (see the module docstring).

    Parameters
    ----------
    node_name : str
    external_loop : bool
        The loop is driven from outside (a composed process, ``pmsm_bringup.composed_loop_node``):
        no timer or thread of its own; the driver calls :meth:`run_loop` from its loop
        thread.
    command_owner : callable, optional
        ``command_owner() -> bool``: while True the commands come through :meth:`take_command`
        only, and ``voltage_command`` messages are not applied (the composed controller's own
        publications coming back, or anyone else's).
    **kwargs
        Forwarded to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
        ``namespace``...).
    """

    def __init__(self, node_name: str = 'sim_plant', external_loop: bool = False,
                 command_owner=None, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.external_loop = bool(external_loop)
        self._command_owner = command_owner
        self._answered = -1         # external loop: samples_published when last answered
        self._kick = threading.Event()
        self.rt_request = RtRequest()
        self.rt_report = None
        self.rt_threads: int | None = None   # threads set by rt.threads process
        self._lock = threading.RLock()
        self._ready = False
        self.params = declare_parameters(self, PARAMS, self._apply)
        p = self.params
        self.rt_request = RtRequest.from_values(p)
        self.clock_mode = p['clock']
        self.rate_hz = p['rate_hz']
        self.period_ns = int(round(1e9 / self.rate_hz))
        self.ts = self.period_ns * 1e-9
        lg = p['load_gain']
        profile = CONVERTERS.with_(ao_min=p['u_min'], ao_max=p['u_max'],
                                   ao_quantize=p['dac_quantization'],
                                   ai_quantize=p['adc_quantization'])
        num, den = list(p['num']), list(p['den'])
        if p['model'] == 'physical':
            self.plant = PhysicalPlant(load_physical_drive(p['physical_drive'] or None),
                                       self.ts, speed_per_volt=p['speed_per_volt'],
                                       noise_std=p['noise_std'], profile=profile,
                                       max_speed=p['max_speed'], io_delay=p['io_delay'],
                                       io_jitter=p['io_jitter'])
        else:
            self.plant = Plant(num, den, self.ts, speed_per_volt=p['speed_per_volt'],
                               load_gain=None if lg < 0 else lg, noise_std=p['noise_std'],
                               profile=profile, max_speed=p['max_speed'],
                               io_delay=p['io_delay'], io_jitter=p['io_jitter'])
        if self.plant.kind == 'physical':
            self._j_load = self.plant.drive.j_load
            if p['load_inertia_scale'] != 1.0:
                self._scale_inertia(float(p['load_inertia_scale']))
        self.guard = CommandGuard(p['u_min'], p['u_max'], p['command_timeout'])
        self.rng = np.random.default_rng(p['seed'])
        # the commands on their way to the model's input (None: the plain zero-order hold)
        self.delay_line = (CommandDelay(self.plant.io, np.random.default_rng(p['io_seed']))
                           if self.plant.io.active else None)
        self.hold_timeout = p['hold_timeout']
        self.wait_for_peers = p['wait_for_peers']
        self.paused = p['paused']
        self.pause_at = p['pause_at']
        # plant state
        self.x = self.plant.scalar_state()
        self.k = 0                  # index of the next sample to publish
        self.load = 0.0             # [N m]
        self.applied = 0.0          # [V] held over the current period
        self.u_eff = 0.0
        self.awaiting = False       # lockstep: sample published, answer pending
        self._deferred: list[float] = []    # lockstep: commands kept while a commander is
        self.defer_deadline = 0.0           # not named yet, and until when (see _answer)
        self._defer_expired = False         # ... that wait timed out in this conflict
        self.hold_deadline = 0.0
        self._start_pending = True          # lockstep: the next sample opens a run (_try_start)
        self._start_deadline = math.inf
        self.samples_published = 0
        self.hold_timeouts = 0
        self.load_rejected = 0
        self.deadlines = (DeadlineAccount(self.period_ns,
                                          int(p['late_tolerance'] * self.period_ns))
                          if self.clock_mode == 'wall' else None)
        self._missed_reported = 0
        self.io = IoWindow() if self.deadlines is not None else None
        self.miss_onset = MissOnset()
        self._state = 'running'
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

        rates = (self.rate_hz, float(p['view_rate_hz']))
        self.pub_speed = tapped_publisher(self, JointState, 'speed', PUB_QOS, *rates)
        self.pub_applied = tapped_publisher(self, Float64, '~/applied_voltage', PUB_QOS, *rates)
        self.pub_load = self.create_publisher(Float64, '~/applied_load', PUB_QOS)
        self.pub_clock = (self.create_publisher(Clock, '/clock', PUB_QOS)
                          if self.clock_mode == 'lockstep' else None)
        self.sub_cmd = self.create_subscription(Float64, 'voltage_command', self._on_command,
                                                LOOP_QOS)
        self.sub_load = self.create_subscription(Float64, 'load_torque', self._on_load,
                                                 LOOP_QOS)
        self.pub_status = self.create_publisher(DiagnosticStatus, '~/status', STATUS_QOS)
        self._last_status: DiagnosticStatus | None = None
        self.diagnostics = Diagnostics(self, lambda: status_parts(self._last_status))
        self.srv_reset = self.create_service(Trigger, '~/reset', self._on_reset)
        self.watch = PublisherWatch(self, 'voltage_command', p['commanders'],
                                    self._on_commanders)
        self._msg = JointState()
        self._msg.name = ['motor']
        self._msg.position = [0.0]
        self._msg.velocity = [0.0]
        # the motor's torque [N m] where the model has one (model physical): effort[0]
        self._effort = getattr(self.plant, 'effort_scalar', None)
        self._msg_applied = Float64()
        self._ready = True
        g = self.plant
        # the model's kernels loaded before the loop starts, not in its first period
        warm = getattr(g, 'warm_up', None)
        warmed = f' (kernels loaded in {warm():.2f} s)' if warm is not None else ''
        self.get_logger().info(
            f'sim_plant: clock={self.clock_mode} rate={self.rate_hz:g} Hz {g.describe()} '
            f'u=[{self.guard.u_min:g}, {self.guard.u_max:g}] V '
            f'speed_per_volt={g.speed_per_volt:.6g} rad/s/V noise_std={g.noise_std:g} V '
            + (g.io.describe() if g.io.active else 'no I/O delay') + warmed)
        if self.clock_mode == 'lockstep':
            self._t0_wall = time.monotonic()
            self.guard.reset(0.0)
            if not self.external_loop:
                self._hold_timer = self.create_timer(0.005, self._lockstep_poll)
        else:
            self._t0_wall = time.monotonic()
            self.guard.reset(self._t0_wall)
            if self.external_loop:
                pass
            elif p['wall_loop'] == 'timer':
                # the timer's phase is the nominal schedule (rcl keeps it when a call is late)
                self._timer_origin_ns = time.monotonic_ns()
                self._wall_timer = self.create_timer(self.ts, self._wall_tick)
            else:
                self._thread = threading.Thread(target=self._wall_thread, name='sim_plant_loop',
                                                daemon=True)
                self._thread.start()
        self.rt_threads = apply_threads_logged(self.rt_request, self.get_logger(),
                                               p['rt.threads'])
        self._status_timer = self.create_timer(p['status_period'], self._publish_status)
        self._publish_status()

    # ----------------------------------------------------------------- parameters
    def _apply(self, values: dict, changed: list[str]) -> None:
        """Take accepted parameter changes (validated by ``PARAMS``) into the running plant."""
        if not self._ready:
            return
        resume = False
        with self._lock:
            for name in changed:
                v = values[name]
                if name == 'load_gain' and self.plant.kind == 'lti':
                    self.plant.load_gain = (
                        derived_load_gain(self.plant.model.num, self.plant.model.den,
                                          self.plant.speed_per_volt)
                        if v < 0 else float(v))
                elif name == 'noise_std':
                    self.plant.noise_std = float(v)
                elif name == 'load_inertia_scale' and self.plant.kind == 'physical':
                    self._scale_inertia(float(v))
                elif name == 'command_timeout':
                    self.guard.command_timeout = float(v)
                elif name == 'hold_timeout':
                    self.hold_timeout = float(v)
                elif name == 'wait_for_peers':
                    self.wait_for_peers = bool(v)
                elif name == 'pause_at':
                    self.pause_at = float(v)
                elif name == 'paused':
                    was = self.paused
                    self.paused = bool(v)
                    resume = was and not self.paused
        if resume:
            self.get_logger().info(f'resumed at t={self.k * self.ts:.6f} s')
            with self._lock:
                self.guard.touch(self._guard_now())
                if self.clock_mode == 'lockstep' and not self.awaiting:
                    self._start_run()
            self._publish_status()
        elif self.paused and self._state == 'running':
            self._pause_schedule()

    def _scale_inertia(self, scale: float) -> None:
        """The physical drive with its load inertia ``scale`` x the file's, from the next
        period on (the state carries on: every variant has the same state)."""
        d = self.plant.drive.with_(j_load=self._j_load * scale)
        self.plant.drive = d
        self.plant.params = d.packed(self.plant.ts)
        self.get_logger().info(f'load inertia x{scale:g}: J_load {d.j_load:.4g} kg m^2, '
                               f'J {d.inertia:.4g} kg m^2')

    # ----------------------------------------------------------------- inputs
    def _guard_now(self) -> float:
        return self.k * self.ts if self.clock_mode == 'lockstep' else time.monotonic()

    def _owned(self) -> bool:
        return self._command_owner is not None and bool(self._command_owner())

    def _submit(self, u: float) -> None:
        res = self.guard.submit(u, self._guard_now())
        if res == REJECTED:
            self.get_logger().warn(
                f'non-finite voltage_command rejected ({self.guard.counters.rejected} so '
                f'far); holding {self.guard.last:g} V', throttle_duration_sec=1.0)
        elif res == CLAMPED:
            self.get_logger().warn(
                f'voltage_command {u:g} V outside [{self.guard.u_min:g}, '
                f'{self.guard.u_max:g}] clamped ({self.guard.counters.clamped} so far)',
                throttle_duration_sec=1.0)

    def take_command(self, u: float) -> None:
        """A command [V] handed over directly (the composed loop's controller), checked and
        clamped like a ``voltage_command`` message; it answers the pending lockstep sample."""
        with self._lock:
            self._answer(u)

    def _on_command(self, msg: Float64) -> None:
        if self._owned():
            return
        with self._lock:
            self._answer(msg.data)
        if self.external_loop:
            self._kick.set()

    def _answer(self, u: float) -> None:
        """Take a command (under the lock); in lockstep it answers the pending sample.

        Lockstep, while the only foreign ``voltage_command`` publishers are ones whose node is
        not known yet (discovery names a node a moment after its endpoint), commands are kept
        in order and sample time stands still: once the newcomer is named they are taken as
        if they had just arrived, through the block if it is a foreign node. Otherwise the 0 V
        of that moment would land on whichever samples discovery's timing picked (a commander
        found late, while an identification's chirp runs, would put 0 V on part of its record).
        After ``hold_timeout`` they are taken through the block, and so is every command
        until that conflict ends (a publisher that is no ROS node is never named)."""
        if self.clock_mode == 'lockstep' and (self._deferred or self._unnamed_block()):
            if not self._deferred:
                self.defer_deadline = time.monotonic() + self.hold_timeout
            self._deferred.append(float(u))
            return
        self._take(u)

    def _take(self, u: float) -> None:
        """Submit a command (under the lock); in lockstep it answers the pending sample."""
        self._submit(u)
        if self.clock_mode == 'lockstep' and self.awaiting and not self._stop.is_set():
            self.awaiting = False
            self._advance()
            self._emit_sample()

    def _unnamed_block(self) -> bool:
        return (self.guard.blocked is not None and not self.watch.check.named
                and not self._defer_expired)

    def _take_deferred(self) -> None:
        """The kept commands, in order, as if they had just arrived (under the lock)."""
        cmds, self._deferred = self._deferred, []
        for u in cmds:
            self._take(u)

    def _on_load(self, msg: Float64) -> None:
        v = float(msg.data)
        if not (math.isfinite(v) and abs(v) <= MAX_LOAD):
            # a finite but absurd load (1e308 N m) would overflow the plant state to inf
            self.load_rejected += 1
            self.get_logger().warn(f'load_torque {v:g} N m rejected (non-finite or beyond '
                                   f'+-{MAX_LOAD:g} N m; {self.load_rejected} so far)',
                                   throttle_duration_sec=1.0)
            return
        with self._lock:
            self.load = v
        self.pub_load.publish(Float64(data=v))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        with self._lock:
            self.x = self.plant.scalar_state()
            self.k = 0
            self.applied = 0.0
            self.u_eff = 0.0
            self.awaiting = False
            self._deferred = []
            # the noise and the I/O jitter from their seeds again: a run after a reset is the
            # run of a fresh start, whatever samples went before (a lockstep plant without an
            # answer goes on one sample per hold_timeout, as many as the wall clock allows)
            self.rng = np.random.default_rng(self.params['seed'])
            if self.delay_line is not None:
                self.delay_line.reset(0.0)
                self.delay_line.rng = np.random.default_rng(self.params['io_seed'])
            self.guard.reset(self._guard_now())
            self._publish_applied(0.0)
            if self.clock_mode == 'wall':
                self._wall_resync = True
            elif not self.paused:
                self._start_run()
        self._kick.set()
        response.success = True
        response.message = ('plant at rest, sample time 0, 0 V applied, noise and I/O jitter '
                            'from their seeds')
        self.get_logger().info('reset: plant at rest, t=0, 0 V')
        return response

    # ----------------------------------------------------------------- the loop
    def _advance(self) -> None:
        """Apply the command for the period that ends now and move the state one period."""
        u, event = self.guard.output(self._guard_now())
        if event == 'stale':
            self.get_logger().warn(
                f'no valid voltage_command for {self.guard.command_timeout:g} s: applying '
                f'{self.guard.safe:g} V until commands return')
        elif event == 'resumed':
            self.get_logger().info('voltage_command resumed')
        self.applied, _ = self.plant.command_scalar(u)
        if self.delay_line is None:
            self.u_eff = self.plant.input_scalar(self.applied, self.load)
            self.x = self.plant.advance_scalar(self.x, self.u_eff)
        else:
            start, switches = self.delay_line.period(self.applied)
            self.x, self.u_eff = self.plant.advance_delayed_scalar(self.x, start, switches,
                                                                   self.load)
        self.k += 1
        self._publish_applied(self.applied)

    def _publish_applied(self, v: float) -> None:
        self._msg_applied.data = float(v)
        self.pub_applied.publish(self._msg_applied)

    def _check_pause_at(self) -> bool:
        """Set ``paused`` if the next sample time reaches ``pause_at``; True when paused."""
        if self.paused:
            return True
        if self.pause_at >= 0.0 and self.k * self.ts >= self.pause_at - 1e-12:
            at = self.pause_at
            self.pause_at = -1.0
            self.paused = True
            self.set_parameters([Parameter('paused', value=True),
                                 Parameter('pause_at', value=-1.0)])
            # (the post-set callback closes the schedule and reports the pause)
            self.get_logger().info(f'paused at t={self.k * self.ts:.6f} s (pause_at={at:g})')
            return True
        return False

    def _pause_schedule(self) -> None:
        """A paused plant owes no periods: close the schedule and report."""
        with self._lock:
            if self.deadlines is not None:
                self.deadlines.stop(time.monotonic_ns())
        self._publish_status()

    def _on_commanders(self, conflict: bool, line: str) -> None:
        # A foreign voltage_command publisher: 0 V until it is gone, then a fresh command.
        with self._lock:
            if conflict:
                self.guard.block(line)
            else:
                self.guard.unblock(self._guard_now())
                self._defer_expired = False
            if self._deferred and not self._unnamed_block():
                self._take_deferred()
        if self.external_loop:
            self._kick.set()
        if conflict and self.watch.check.named:
            self.get_logger().error(line + ': applying 0 V until it is gone')
        else:
            self.get_logger().info(line + (': applying 0 V' if conflict
                                           else ': commands accepted again'))
        self._publish_status()

    def _publish_status(self) -> None:
        """``~/status``: state, deadline accounting and counters (pmsm_daq_bridge.ros_status)."""
        with self._lock:
            if self._stop.is_set():
                state = 'stopped'
            else:
                state = 'paused' if self.paused else 'running'
            self._state = state
            stats = (self.deadlines.stats(time.monotonic_ns())
                     if self.deadlines is not None else None)
            c = self.guard.counters
            counters = {'clock': self.clock_mode, 'rate_hz': self.rate_hz,
                        'samples': self.samples_published, 'commands_accepted': c.accepted,
                        'commands_clamped': c.clamped, 'commands_rejected': c.rejected,
                        'watchdog_events': c.stale_events, 'watchdog_zero': self.guard.stale,
                        'lockstep_holds': self.hold_timeouts, 'load_rejected': self.load_rejected,
                        'applied_voltage': self.applied, 'io_delay_s': self.plant.io.delay,
                        'io_jitter_s': self.plant.io.jitter,
                        'foreign_commanders': self.watch.check.status(),
                        'commander_conflicts': self.watch.check.conflicts,
                        'loop': ('composed' if self.external_loop else
                                 (self.params['wall_loop'] if self.clock_mode == 'wall'
                                  else 'lockstep'))}
            counters.update(rt_status(self.rt_report, self.rt_threads))
            # the window's copy under the lock, its statistics after it (the loop thread
            # waits on this lock each period)
            io_window = self.io.take() if self.io is not None else None
            if self.deadlines is not None and self.deadlines.running:
                counters['schedule_origin_unix_ns'] = (
                    self.deadlines.t0 + time.time_ns() - time.monotonic_ns())
            if self.deadlines is not None:
                counters['misses'] = self.deadlines.take_misses_text()
                counters['misses_dropped'] = self.deadlines.misses_dropped
            missed = stats.missed if stats is not None else 0
            level = (WARN if missed > self._missed_reported or self.guard.stale
                     or self.guard.blocked is not None else OK)
            self._missed_reported = missed
            began = self.miss_onset.update(missed, time.monotonic())
            if self.deadlines is not None:
                counters['miss_episodes'] = self.miss_onset.episodes
        if io_window is not None:
            counters.update({k: v for k, v in io_window.summary().items()
                             if not k.startswith(('sample_to_write', 'ai_samples'))})
        counters['speed_subscribers'] = speed_subscribers(self.pub_speed)
        if began:
            self.get_logger().warn(
                f'deadline misses began: {missed} of {stats.periods} periods missed '
                f'(late {stats.late}, overruns {stats.overruns}, skipped {stats.skipped}; '
                f"worst period's work {counters['io_us_max_all']:.0f} us against a period of "
                f'{self.period_ns * 1e-3:.0f} us); counted on ~/status, said again only after '
                f'{self.miss_onset.quiet_s:g} s without a miss')
        if not self.context.ok():
            return
        try:
            self._last_status = status_message(self.get_fully_qualified_name(), state,
                                               level, stats, counters)
            self.pub_status.publish(self._last_status)
        except Exception:  # noqa: BLE001 - a status at shutdown is best effort
            if state != 'stopped':
                raise

    def _emit_sample(self, stamp_ns: int | None = None) -> bool:
        """Publish sample ``k`` unless paused; in lockstep also /clock and wait for its answer."""
        if self._check_pause_at():
            return False
        lockstep = self.clock_mode == 'lockstep'
        if lockstep:
            stamp_ns = self.k * self.period_ns
            c = Clock()
            c.clock = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
            self.pub_clock.publish(c)
        speed = self.plant.measure_scalar(self.x, self.u_eff, self.rng)
        m = self._msg
        m.header.stamp.sec = stamp_ns // 1_000_000_000
        m.header.stamp.nanosec = stamp_ns % 1_000_000_000
        m.velocity = [speed]
        if self._effort is not None:
            m.effort = [self._effort(self.x)]
        if lockstep:
            self.awaiting = True
            self.hold_deadline = time.monotonic() + self.hold_timeout
        self.pub_speed.publish(m)
        self.samples_published += 1
        return True

    def _lockstep_poll(self) -> None:
        with self._lock:
            if self.paused or self._stop.is_set():
                return
            if not self.awaiting:
                if self._start_pending:
                    self._try_start()
                return
            if self._deferred:
                if time.monotonic() > self.defer_deadline:
                    self.get_logger().warn(
                        f'lockstep: a voltage_command publisher still has no node name after '
                        f'{self.hold_timeout:g} s; taking the {len(self._deferred)} kept '
                        'command(s) and the next ones through the block (0 V)',
                        throttle_duration_sec=1.0)
                    self._defer_expired = True
                    self._take_deferred()
                return
            if time.monotonic() > self.hold_deadline:
                self.hold_timeouts += 1
                self.get_logger().warn(
                    f'lockstep: no answer to sample {self.k} within {self.hold_timeout:g} s; '
                    f'applying the last command ({self.hold_timeouts} holds)',
                    throttle_duration_sec=1.0)
                self.awaiting = False
                self._advance()
                self._emit_sample()

    def _start_run(self) -> None:
        """Lockstep: the next sample opens a run (start, resume, reset): published as soon
        as :meth:`_try_start` lets it, else by the poll (under the lock)."""
        self._start_pending = True
        self._start_deadline = time.monotonic() + self.hold_timeout
        self._try_start()

    def _try_start(self) -> bool:
        """Publish the sample that opens a run once its readers can take it (under the lock).

        Sample 0 of the plant's life waits for its peers (:meth:`_peers_ready`). Every later
        start (a resume, a reset) waits until this writer has matched every ``speed``
        subscriber the graph knows (a recorder started for the run: a sample published
        before the match never reaches it), at most ``hold_timeout``. A resume used to
        publish its sample at once: a plant started paused and resumed by a parameter call
        sent sample 0 before its writer had matched the controller's reader (seen under
        load: the controller never got it, the plant held for ``hold_timeout``)."""
        if self.wait_for_peers:
            if self.samples_published == 0:
                if not self._peers_ready():
                    if not getattr(self, '_said_waiting', False):
                        self._said_waiting = True
                        self.get_logger().info('lockstep: waiting for a speed subscriber and '
                                               'a voltage_command publisher')
                    return False
            elif not self._readers_matched():
                if time.monotonic() < self._start_deadline:
                    return False
                self.get_logger().warn(
                    f'lockstep: a speed subscriber of the graph is still not matched after '
                    f'{self.hold_timeout:g} s; resuming without it', throttle_duration_sec=1.0)
        self._start_pending = False
        return self._emit_sample()

    def _readers_matched(self) -> bool:
        """Every ``speed`` subscriber of the graph is matched by this writer."""
        return (self.pub_speed.get_subscription_count()
                >= self.count_subscribers(self.pub_speed.topic_name))

    def _peers_ready(self) -> bool:
        # Every speed subscriber the graph knows of must be matched by this writer (a recorder
        # matched first must not release sample 0 before the controller's reader is matched:
        # that volatile sample would never reach it), and a command publisher matched here.
        matched = self.pub_speed.get_subscription_count()
        readers = self.get_subscriptions_info_by_topic(self.pub_speed.topic_name)
        every = matched >= len(readers)
        if self.external_loop and self._owned():
            # the commands come from the composed controller, not over DDS
            return every
        if not (matched > 0 and every and self.sub_cmd.get_publisher_count() > 0):
            return False
        # and every process that publishes voltage_command has its speed reader in the graph
        # (discovery delivers a process's publishers and subscriptions separately, seconds
        # apart on a loaded machine: a recorder matched and the controller's publisher known
        # let sample 0 go before the controller's reader was, and the sample never reached it)
        if not self._commanders_listen(readers):
            return False
        # and the command publishers all known and allowed (a commander discovered before its
        # node's name is held at 0 V for a moment: that moment must come before sample 0, or
        # a lockstep run would depend on discovery's timing)
        if self.watch.check.enabled:
            self.watch.poll()
            return not self.watch.conflict
        return True

    def _commanders_listen(self, readers) -> bool:
        """Every participant (process) with a ``voltage_command`` publisher has one of the
        ``speed`` subscriptions ``readers`` (the graph's endpoint infos)."""
        def participants(infos) -> set[bytes]:
            return {Endpoint('', bytes(i.endpoint_gid)).participant for i in infos}

        pubs = participants(self.get_publishers_info_by_topic(self.sub_cmd.topic_name))
        return pubs <= participants(readers)

    def _timer_phase(self, t_ns: int) -> int:
        """The wall timer's last call time [ns, monotonic] at or before ``t_ns`` (its phase)."""
        acc = self.deadlines
        k = (t_ns - self._timer_origin_ns + acc.early_ns) // self.period_ns
        return self._timer_origin_ns + k * self.period_ns

    def _wall_tick(self, nominal_ns: int | None = None, answer=None) -> None:
        """One wall-clock period; ``nominal_ns``: its deadline (thread), else the timer's;
        ``answer(stamp, speed) -> u or None``: the composed controller, called on the sample
        (its command applies from the next deadline on)."""
        start = time.monotonic_ns()
        with self._lock:
            if self.paused or self._stop.is_set():
                return
            acc = self.deadlines
            if not acc.running:
                acc.start(self._timer_phase(start) if nominal_ns is None else nominal_ns)
            if getattr(self, '_wall_resync', False):
                self._wall_resync = False
            elif self.k > 0 or self.samples_published > 0:
                self._advance()
            t1 = time.monotonic_ns()
            stamp_ns = time.time_ns()
            if self._emit_sample(stamp_ns):
                if answer is not None:
                    u = answer(*self._last_sample())
                    if u is not None:
                        self._submit(u)
                end = time.monotonic_ns()
                acc.record(start, end)
                # "write": the model step under the command; "read": the sample, published
                self.io.record(end - t1, t1 - start, end - start)

    def _last_sample(self) -> tuple[float, float]:
        """(stamp [s], speed [rad/s]) of the sample just published, the stamp read from the
        message as a subscriber reads it (``sec + 1e-9 nanosec``: the same dt to the bit)."""
        st = self._msg.header.stamp
        return st.sec + 1e-9 * st.nanosec, self._msg.velocity[0]

    def apply_rt(self) -> None:
        """Apply the ``rt.*`` settings to the calling (loop) thread; refusals are logged."""
        self.rt_report = apply_logged(self.rt_request, self.get_logger())

    def run_loop(self, answer=None) -> None:
        """The loop of an external driver, in its own thread until :meth:`stop`: wall clock,
        the periods on absolute deadlines; lockstep, each sample answered by ``answer`` at
        once (see :meth:`_wall_tick`; a None answer: the plant waits for ``voltage_command``
        as usual)."""
        self._thread = threading.current_thread()   # stop() joins it
        if self.clock_mode == 'wall':
            self._wall_thread(answer)
        else:
            self._lockstep_thread(answer)

    def _lockstep_thread(self, answer) -> None:
        self.apply_rt()
        acked = 0
        while not self._stop.is_set() and self.context.ok():
            stepped = False
            try:
                with self._lock:
                    pending = (self.awaiting and not self.paused and not self._stop.is_set()
                               and self._answered != self.samples_published)
                    if pending and answer is not None:
                        self._answered = self.samples_published
                        u = answer(*self._last_sample())
                        if u is not None:
                            self.take_command(u)
                            stepped = True
                if not stepped:
                    self._lockstep_poll()
            except Exception as e:  # noqa: BLE001 - keep the loop alive; report and go on
                if not self.context.ok():
                    break
                self.get_logger().error(f'sample failed: {e!r}', throttle_duration_sec=1.0)
            if stepped:
                # back-pressure: a flat-out loop must not outrun its reliable readers (the
                # recorder) by more than a fraction of the writers' history
                if self.samples_published - acked >= ACK_EVERY:
                    acked = self.samples_published
                    self.pub_speed.wait_for_all_acked(ACK_TIMEOUT)
                continue
            self._kick.wait(0.005)
            self._kick.clear()

    def _wall_thread(self, answer=None) -> None:
        set_timer_slack_ns(1)
        self.apply_rt()
        period = self.period_ns
        deadline = time.monotonic_ns()
        while not self._stop.is_set():
            deadline += period
            now = time.monotonic_ns()
            delay = deadline - now
            if delay > 0:
                time.sleep(delay * 1e-9)
            elif -delay > period:
                # late by more than a period: the periods in between are skipped (the deadline
                # accounting counts them); keep the phase of the schedule, no burst
                deadline += (-delay // period) * period
            if self._stop.is_set() or not self.context.ok():
                break
            if self.paused:
                deadline = time.monotonic_ns()
                continue
            try:
                self._wall_tick(deadline, answer)
            except Exception as e:  # noqa: BLE001 - keep the loop alive; report and go on
                if not self.context.ok():
                    break
                self.get_logger().error(f'sample failed: {e!r}', throttle_duration_sec=1.0)

    # ----------------------------------------------------------------- shutdown
    def stop(self) -> None:
        """Stop the loop and apply 0 V (called on shutdown)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        for timer in (getattr(self, '_wall_timer', None), getattr(self, '_hold_timer', None)):
            if timer is not None:
                timer.cancel()
        with self._lock:
            self.applied = 0.0
            self.u_eff = 0.0
            self.awaiting = False
            if self.context.ok():
                try:
                    self._publish_applied(0.0)
                except Exception:  # noqa: BLE001 - publishing at shutdown is best effort
                    pass
        c = self.guard.counters
        d = ''
        if self.deadlines is not None:
            s = self.deadlines.stats(time.monotonic_ns())
            d = (f' overruns={s.overruns} periods={s.periods} on_time={s.on_time} '
                 f'late={s.late} skipped={s.skipped}')
        self.get_logger().info(
            f'stopped: 0 V applied; samples={self.samples_published} accepted={c.accepted} '
            f'clamped={c.clamped} rejected={c.rejected} stale={c.stale_events} '
            f'holds={self.hold_timeouts}{d}')
        self._publish_status()

    def destroy_node(self) -> None:
        if not self._stop.is_set():
            self.stop()
        super().destroy_node()


def main(args=None) -> None:
    from pmsm_common.exits import exit_now

    exit_now(run_node(SimPlantNode, 'sim_plant', args))


if __name__ == '__main__':
    main()
