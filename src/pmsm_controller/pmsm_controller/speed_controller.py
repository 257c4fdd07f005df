"""The speed controller's per-sample handling around the law, for the node and the replay.

:class:`SpeedController` owns the law's state and everything the controller does with a
speed sample besides the law itself, once, without rclpy: the node ``fstpid_controller``
is ROS glue around it, and the replay check (``pmsm_bringup.replay_core``) feeds it the
recorded events, so a change here changes both (and the reference bags say whether it
still reproduces the recorded runs)::

    ctl = SpeedController({'kp': 0.1, 'ki': 2.0, 'mode': 'pid'})
    ctl.on_reference(20 * math.pi)            # rad/s; non-finite: ignored and counted
    u = ctl.on_sample(stamp, speed, now)      # V to publish, or None in mode off
    ctl.on_foreign_command(u_other)           # mode off: another node's command, tracked
    if ctl.overdue(now):                      # no valid sample for stale_timeout
        u = ctl.on_timeout()                  # 0 V to publish (None in mode off), stale
    u = ctl.hold('second plant on speed')     # samples not trusted: stale, 0 V until ...
    ctl.release()                             # ... the next valid sample resumes
    ctl.configure({'kp': 0.2, 'ki': 3.0})     # validated as a whole, applied at once
    ctl.reset()                               # law state at rest
    ctl.last_terms.p, ctl.mode, ctl.bad_speed

Per speed sample (``on_sample``), in this order:

* while held (:meth:`SpeedController.hold`: another node than the plant publishes ``speed``,
  :mod:`pmsm_common.exclusive`) a sample is counted and answered with 0 V, nothing else;
* a non-finite speed is ignored and counted (``bad_speed``); it is answered with the held
  output (0 V while stale), the law state is untouched;
* ``dt = stamp - stamp_prev`` of the previous valid sample; ``1 / rate_hz`` for the first
  sample (after start or a reset) and whenever the difference is not in ``(0, max_dt]``
  (counted, ``dt_guarded``);
* back from stale: the derivative history restarts on this sample (a mode-off step of the
  law) and the law continues bumplessly from the 0 V that was applied;
* the law (:func:`pmsm_controller.law.step_one`) with the reference in force; a finite sample
  that overflows the law (status reject, e.g. 1e308 rad/s) leaves the state untouched, is
  counted as a bad speed and is answered with the held output;
* mode ``off``: the law's off step (it keeps the derivative history); nothing to publish;
* the rate check: every :data:`RATE_WINDOW` valid stamp differences, their median is the
  measured sample period (:attr:`SpeedController.measured_rate_hz`); one that differs from
  ``1 / rate_hz`` by more than :data:`RATE_TOLERANCE` is said once (event ``'rate_mismatch'``)
  until the rate agrees again (``'rate_ok'``): a plant on another drive profile than the
  controller, or a loop that cannot keep its rate.

The settings (:data:`SETTINGS`) are the node's law parameters with their defaults and
ranges; :func:`check_settings` is the whole-set check (the node's on-set validation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np
from pmsm_common.drive import DRIVE
from pmsm_common.params import Param

from pmsm_controller import law
from pmsm_controller.controllers import DEFAULT as DEFAULT_MODE
from pmsm_controller.controllers import GAINS, MODE_NAMES, MODE_OFF, MODES
from pmsm_controller.rules import FuzzyTables, load_rules

__all__ = ['SETTINGS', 'ADDED_SETTINGS', 'Terms', 'SpeedController', 'check_settings',
           'settings_defaults', 'missing_settings']

TRACKING_TAU_MIN = 1e-6   # s, smallest explicit back-calculation time constant
RATE_WINDOW = 64          # stamp differences per rate check
RATE_TOLERANCE = 0.10     # relative difference of the measured and the nominal period
# Columns read or written per sample (module constants: no attribute lookup in the loop).
_S_U, _S_DF, _S_EF = law.S_U, law.S_DF, law.S_EF
_T_STATUS, _ST_REJECT = law.T_STATUS, law.ST_REJECT
_step_one = law.step_one


def _tracking_tau(v: float) -> str | None:
    if v == 0.0 or v >= TRACKING_TAU_MIN:
        return None
    return f'give 0 (derived from the gains) or at least {TRACKING_TAU_MIN:g} s, got {v}'


_SPAN = DRIVE.u_max - DRIVE.u_min
_DAC = f'(DAC range {DRIVE.u_min:g}..{DRIVE.u_max:g} V)'

SETTINGS: tuple[Param, ...] = (
    *(Param(g.name, g.default, f'{g.description} [{g.unit}]', lo=g.lo, hi=g.hi)
      for g in GAINS.values() if g.name in ('kp', 'ki', 'kd')),
    Param('mode', DEFAULT_MODE, f'control law: {" | ".join(MODE_NAMES)}', choices=MODE_NAMES),
    *(Param(g.name, g.default, f'{g.description} [{g.unit}]', lo=g.lo, hi=g.hi)
      for g in GAINS.values() if g.name not in ('kp', 'ki', 'kd')),
    Param('d_filter_tau', law.DEFAULTS['d_filter_tau'],
          'derivative filter time constant Tf [s] (0: unfiltered)', lo=0.0, hi=10.0),
    Param('derivative_on', 'measurement',
          'derivative on: measurement (no kick on reference steps) | error',
          choices=tuple(law.DERIVS)),
    Param('anti_windup', 'back_calculation',
          'anti-windup: back_calculation | conditional_integration | none',
          choices=tuple(law.ANTI_WINDUPS)),
    Param('tracking_tau', law.DEFAULTS['tracking_tau'],
          'back-calculation tracking time constant Tt [s] (0: sqrt(kd/ki), or kp/ki when '
          'kd = 0)', lo=0.0, hi=100.0, check=_tracking_tau),
    Param('stale_timeout', 0.1,
          'no valid speed sample for this long [s] -> 0 V and the stale flag', lo=1e-3, hi=60.0),
    Param('rate_hz', DRIVE.rate_hz,
          'nominal sample rate [Hz]: dt of the first sample and of guarded gaps', lo=1.0,
          hi=1.0e5),
    Param('max_dt', 0.05, 'a stamp difference above this [s] is a gap: use 1/rate_hz instead',
          lo=1e-5, hi=10.0),
    Param('u_min', DRIVE.u_min, f'output clamp, low [V] {_DAC}', lo=DRIVE.u_min,
          hi=DRIVE.u_max, read_only=True),
    Param('u_max', DRIVE.u_max, f'output clamp, high [V] {_DAC}', lo=DRIVE.u_min,
          hi=DRIVE.u_max, read_only=True),
    Param('rules_file', '', 'fuzzy rules YAML ("" = packaged default)', read_only=True),
    Param('setpoint_weight', law.DEFAULTS['setpoint_weight'],
          'setpoint weight b of the proportional term: P = kp (b r - y) (1: on the error, '
          '0: on the measurement)', lo=0.0, hi=1.0),
    Param('d_setpoint_weight', law.DEFAULTS['d_setpoint_weight'],
          'setpoint weight c of the derivative with derivative_on measurement: D on c r - y '
          '(0: on the measurement)', lo=0.0, hi=1.0),
    Param('i_deadband', law.DEFAULTS['i_deadband'],
          'no integration while |error| <= this [rad/s] (0: none)', lo=0.0, hi=1.0e4),
    Param('i_min', -_SPAN, 'integral-term clamp, low [V] (-.inf: none; default '
          '-(u_max - u_min)); with setpoint_weight b < 1 about kp (1 - b) r', allow_inf=True),
    Param('i_max', _SPAN, 'integral-term clamp, high [V] (.inf: none; default u_max - u_min)',
          allow_inf=True),
    Param('reset_keeps_integral', False,
          '~/reset keeps the integral term (clears only the history and the last output)'),
)
"""The controller's settings: name, default, range, text (the node declares them)."""

ADDED_SETTINGS = frozenset({'setpoint_weight', 'd_setpoint_weight', 'i_deadband', 'i_min',
                            'i_max', 'reset_keeps_integral', 'kp1_scale', 'ki1_scale',
                            'kd1_scale'})
"""Settings newer than the first recorded runs: a run recorded without them replays with
their defaults, which are the earlier behaviour (``i_min``, ``i_max``: the span of the
recorded ``u_min``, ``u_max``)."""

_BY_NAME = {p.name: p for p in SETTINGS}


def settings_defaults() -> dict[str, Any]:
    """``{name: default}`` of :data:`SETTINGS`."""
    return {p.name: p.default for p in SETTINGS}


def missing_settings(values: Mapping[str, Any]) -> list[str]:
    """The settings a configuration needs and ``values`` lacks (added ones have defaults)."""
    return [p.name for p in SETTINGS if p.name not in values and p.name not in ADDED_SETTINGS]


def _resolve(values: Mapping[str, Any]) -> dict[str, Any]:
    v = {**settings_defaults(), **{k: x for k, x in values.items() if k in _BY_NAME}}
    span = float(v['u_max']) - float(v['u_min'])
    if 'i_min' not in values:
        v['i_min'] = -span
    if 'i_max' not in values:
        v['i_max'] = span
    return v


def _build(v: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    if v['derivative_on'] == 'error' and v['d_setpoint_weight'] != 0.0:
        raise ValueError('d_setpoint_weight applies to derivative_on: measurement (the '
                         'error derivative is c = 1): set it to 0 or use measurement')
    p = law.pack_params(**{g: v[g] for g in GAINS}, u_min=v['u_min'], u_max=v['u_max'],
                        d_filter_tau=v['d_filter_tau'], tracking_tau=v['tracking_tau'],
                        i_min=v['i_min'], i_max=v['i_max'],
                        setpoint_weight=v['setpoint_weight'],
                        d_setpoint_weight=v['d_setpoint_weight'], i_deadband=v['i_deadband'])
    o = law.pack_options(v['mode'], v['derivative_on'], v['anti_windup'])
    return p, o


def check_settings(values: Mapping[str, Any]) -> str | None:
    """Whole-set check of a complete set of settings: the reason it is refused, or None."""
    try:
        _build(_resolve(values))
    except (ValueError, TypeError, KeyError) as exc:
        return str(exc)
    return None


class Terms(NamedTuple):
    """The law's terms of the last sample (``pmsm_controller.law.TERM_NAMES``)."""

    u: float
    error: float
    p: float
    i: float
    d: float
    kp_eff: float
    ki_eff: float
    kd_eff: float
    saturated: float
    status: float
    kp1: float
    ki1: float
    kd1: float
    derror: float


assert Terms._fields == law.TERM_NAMES


class SpeedController:
    """The speed controller of one drive: the law, its state and the sample handling.

    Parameters
    ----------
    values : mapping, optional
        Settings (names of :data:`SETTINGS`; the others take their defaults).
    tables : FuzzyTables, optional
        Rule base; default: loaded from ``values['rules_file']`` ('' = packaged default).
    on_event : callable, optional
        ``on_event(kind, text)`` on notable events, for logging: ``'bad_speed'``,
        ``'overflow'``, ``'bad_reference'``, ``'stale'``, ``'resumed'``, ``'rate_mismatch'``,
        ``'rate_ok'``.

    Raises
    ------
    ValueError
        Settings the law refuses (the message says which); a bad rules file
        (:class:`pmsm_controller.rules.RulesError`).
    """

    def __init__(self, values: Mapping[str, Any] | None = None,
                 tables: FuzzyTables | None = None,
                 on_event: Callable[[str, str], None] | None = None) -> None:
        vals = _resolve(values or {})
        self.tables = tables if tables is not None else load_rules(vals['rules_file'] or None)
        self.on_event = on_event
        self._state = law.init_state(1)
        self._s = self._state[0]
        self._terms = np.full((1, law.NT), np.nan)
        self._t = self._terms[0]
        self._h, self._xs, self._res = law.make_scratch()
        self._in_mf, self._out_mf, self._rules = (self.tables.in_mf, self.tables.out_mf,
                                                  self.tables.rules)
        self._apply(vals)
        self.reference = 0.0
        self.stale = False
        self.held: str | None = None
        self._prev_stamp: float | None = None
        self._last_valid: float | None = None
        self.samples = 0
        self.bad_speed = 0
        self.bad_reference = 0
        self.dt_guarded = 0
        self.last_dt = math.nan
        self.last_speed = math.nan
        self.last_stamp = math.nan
        self.reference_t = math.nan
        self._dts = np.empty(RATE_WINDOW)
        self._n_dt = 0
        self.measured_rate_hz = math.nan
        self.rate_mismatch = False

    # -- settings ------------------------------------------------------------------------
    def _apply(self, vals: dict[str, Any]) -> None:
        params, opts = _build(vals)
        off = opts.copy()
        off[0, law.O_MODE] = MODE_OFF
        self._values = vals
        self._params, self._opts, self._opts_off = params, opts, off
        self._p, self._o, self._o_off = params[0], opts[0], off[0]
        self._active = MODES[vals['mode']] != MODE_OFF
        self._nominal = 1.0 / float(vals['rate_hz'])
        self._max_dt = float(vals['max_dt'])
        self._stale_timeout = float(vals['stale_timeout'])

    def configure(self, values: Mapping[str, Any]) -> None:
        """Change settings (the others keep their values), all at once: the next sample sees
        every one of them. ``rules_file`` is read once, at construction.

        Raises
        ------
        ValueError
            Refused as a whole (nothing changes).
        """
        new = dict(self._values)
        new.update({k: v for k, v in values.items() if k in _BY_NAME})
        self._apply(new)

    def set_gains(self, **gains: float) -> None:
        """``set_gains(kp=..., ki=..., kd=...)``: :meth:`configure` with gains only."""
        unknown = sorted(set(gains) - set(GAINS))
        if unknown:
            raise ValueError(f'unknown gain {unknown[0]!r} (one of {", ".join(GAINS)})')
        self.configure(gains)

    @property
    def values(self) -> dict[str, Any]:
        """The settings in force (a copy)."""
        return dict(self._values)

    @property
    def mode(self) -> str:
        """The mode in force: ``'off'`` or a controller type name."""
        return self._values['mode']

    @property
    def mode_code(self) -> int:
        """The law's code of :attr:`mode`."""
        return MODES[self._values['mode']]

    @property
    def active(self) -> bool:
        """True unless the mode is ``off`` (then nothing is published)."""
        return self._active

    @property
    def output(self) -> float:
        """The last output of the law [V] (what a held sample answers)."""
        return float(self._s[law.S_U])

    @property
    def last_terms(self) -> Terms:
        """The law's terms of the last sample (NaN where the sample computed none)."""
        return Terms(*self._t.tolist())

    # -- events --------------------------------------------------------------------------
    def _event(self, kind: str, text: str) -> None:
        if self.on_event is not None:
            self.on_event(kind, text)

    def warm_up(self) -> None:
        """Load (or compile) the jitted law now, not inside the first sample."""
        st, tm = law.init_state(1), np.empty((1, law.NT))
        fz = law.pack_options('fstpid')
        law.step_one(self._p, fz[0], self._in_mf, self._out_mf, self._rules, 1.0, 0.0, 1e-3,
                     st[0], tm[0], self._h, self._xs, self._res)

    def on_reference(self, r: float) -> bool:
        """A new reference [rad/s]; a non-finite one is ignored and counted (returns False).

        A new value is in force from the next sample on: :attr:`reference_t` is then the stamp
        of the last sample handled (NaN: none since start or reset)."""
        if not math.isfinite(r):
            self.bad_reference += 1
            self._event('bad_reference', f'non-finite speed_reference ignored '
                        f'({self.bad_reference})')
            return False
        if float(r) != self.reference:
            self.reference_t = self.last_stamp
        self.reference = float(r)
        return True

    def on_sample(self, stamp: float, speed: float, now: float | None = None) -> float | None:
        """One speed sample: the command to publish [V], or None in mode off.

        Parameters
        ----------
        stamp : float [s]
            Sample time (``header.stamp``): dt is the difference of successive stamps.
        speed : float [rad/s]
        now : float [s], optional
            The watchdog's clock at arrival (for :meth:`overdue`).
        """
        self.samples += 1
        if now is not None and self._last_valid is None:
            self._last_valid = now
        if self.held is not None:
            if now is not None:
                self._last_valid = now
            if not self.stale:
                # a hold whose 0 V was not published (a lockstep plant): it takes effect with
                # this answer
                self._go_stale(f'{self.held}: 0 V, stale')
            # the held sample is the one now answered (~/state rows carry its stamp)
            self.last_stamp, self.last_speed = stamp, speed
            return 0.0 if self._active else None
        s = self._s
        if not math.isfinite(speed):
            self.bad_speed += 1
            self.last_speed = speed
            self._event('bad_speed', f'non-finite speed sample ignored ({self.bad_speed})')
            u = 0.0 if self.stale else float(s[_S_U])
            return u if self._active else None
        prev = self._prev_stamp
        if prev is None:
            dt = self._nominal
        else:
            dt = stamp - prev
            if not (0.0 < dt <= self._max_dt):
                dt = self._nominal
                self.dt_guarded += 1
            else:
                self._dts[self._n_dt] = dt
                self._n_dt += 1
                if self._n_dt == RATE_WINDOW:
                    self._check_rate()
        self._prev_stamp = stamp
        if now is not None:
            self._last_valid = now
        self.last_dt = dt
        self.last_speed = speed
        self.last_stamp = stamp
        r = self.reference
        t = self._t
        if self.stale:
            # Back from stale: restart the derivative history on this sample and continue
            # bumplessly from the 0 V that was applied.
            _step_one(self._p, self._o_off, self._in_mf, self._out_mf, self._rules, r, speed,
                      dt, s, t, self._h, self._xs, self._res)
            self.stale = False
            self._event('resumed', 'speed samples back: leaving stale state')
        u = _step_one(self._p, self._o, self._in_mf, self._out_mf, self._rules, r, speed, dt,
                      s, t, self._h, self._xs, self._res)
        if t[_T_STATUS] == _ST_REJECT:
            # A finite but absurd sample (e.g. 1e308 rad/s) overflows the law: the state is
            # untouched and the last command held.
            self.bad_speed += 1
            self._event('overflow', f'speed sample {speed:g} rad/s overflows the law: '
                        f'ignored ({self.bad_speed})')
        return u if self._active else None

    def _check_rate(self) -> None:
        self._n_dt = 0
        period = float(np.median(self._dts))
        self.measured_rate_hz = 1.0 / period
        nominal_hz = 1.0 / self._nominal
        off = abs(period / self._nominal - 1.0) > RATE_TOLERANCE
        if off and not self.rate_mismatch:
            self.rate_mismatch = True
            self._event('rate_mismatch',
                        f'speed samples arrive at {self.measured_rate_hz:.4g} Hz (median stamp '
                        f'difference {period * 1e3:.4g} ms), the controller runs at '
                        f'rate_hz {nominal_hz:g} Hz: are the plant and the controller on the '
                        'same drive profile?')
        elif not off and self.rate_mismatch:
            self.rate_mismatch = False
            self._event('rate_ok', f'speed samples at {self.measured_rate_hz:.4g} Hz again, '
                        f'the nominal {nominal_hz:g} Hz')

    def on_foreign_command(self, u: float) -> None:
        """Another node's command [V] while off: the next active sample starts from it
        (clamped to the output range; ignored when active or not finite)."""
        if self._active or not math.isfinite(u):
            return
        p = self._p
        law.track_output(self._state, min(max(u, p[law.P_UMIN]), p[law.P_UMAX]),
                         out=self._state)

    def overdue(self, now: float) -> bool:
        """True when a sample has been seen, no valid one for ``stale_timeout`` [s] until
        ``now`` (the clock passed to :meth:`on_sample`), and the controller is not stale."""
        return (not self.stale and self._last_valid is not None
                and now - self._last_valid > self._stale_timeout)

    def overdue_by(self, now: float) -> float:
        """How long past its deadline ``now`` is [s]: ``now`` - the last valid sample -
        ``stale_timeout`` (NaN before the first one)."""
        if self._last_valid is None:
            return math.nan
        return now - self._last_valid - self._stale_timeout

    def on_timeout(self) -> float | None:
        """No valid sample for too long: stale, output 0 V, derivative filters cleared.

        Returns 0.0 (the command to publish) or None in mode off."""
        self._go_stale(f'no valid speed sample for {self._stale_timeout} s: 0 V, stale')
        return 0.0 if self._active else None

    def hold(self, reason: str, publish: bool = True) -> float | None:
        """The speed samples are not to be trusted (``reason``: e.g. a second publisher of
        ``speed``): stale, 0 V, derivative filters cleared, samples answered with 0 V until
        :meth:`release`. Returns 0.0 (the command to publish) or None in mode off.

        ``publish`` False: the 0 V is not published (a lockstep plant would take it for the
        answer to its pending sample); the stale state then begins with the first sample
        answered while held, and a hold released before any sample leaves the law as it
        was (a lockstep run does not depend on when discovery named the plant)."""
        if self.held is None and not self.stale and publish:
            self._go_stale(f'{reason}: 0 V, stale')
        self.held = str(reason)
        return 0.0 if self._active else None

    def release(self) -> None:
        """End a :meth:`hold`: the next valid sample leaves the stale state bumplessly (its dt
        is the nominal one)."""
        if self.held is None:
            return
        self.held = None
        if self.stale:
            self._prev_stamp = None

    def _go_stale(self, text: str) -> None:
        self.stale = True
        s = self._s
        s[_S_U] = 0.0
        s[_S_DF] = 0.0
        s[_S_EF] = 0.0
        self._event('stale', text)

    def reset(self, keep_integral: bool | None = None) -> None:
        """Law state at rest: no history, last output 0 V, integral 0 (kept with
        ``keep_integral``; default: the ``reset_keeps_integral`` setting). The next sample
        takes ``1 / rate_hz`` as its dt; the reference stays, in force from that sample on
        (no sample handled since: ``last_stamp`` and ``reference_t`` NaN, the sample stamps of
        a lockstep plant start again at 0)."""
        keep = self._values['reset_keeps_integral'] if keep_integral is None else keep_integral
        law.reset_state(self._state, keep_integral=bool(keep), out=self._state)
        self._prev_stamp = None
        self.last_stamp = self.reference_t = math.nan
        if self.held is None:
            # at rest: the next sample starts the law from the reset state, not a return from
            # stale (a hold at start-up, before the plant's name was known, made the first
            # answer of the run after the reset the bumpless 0 V)
            self.stale = False
