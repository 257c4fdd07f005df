"""Batched closed-loop step simulation: the controller law of pmsm_controller on a model.

The plant is the identified model ``G(s) = num(s) / den(s)`` in topic units (speed [rad/s]
per drive-input volt; or the model as zeros-poles-gain or state space, for one of high order:
:mod:`pmsm_identification.lti`), driven through a zero-order hold at the controller period ``Ts``,
strictly proper so ``y`` does not depend on the same sample's command, with the loop's I/O
delay ``io_delay = m Ts + f`` (``0 <= f < Ts``): the command computed from the speed sampled
at ``t_k`` reaches the drive at ``t_k + io_delay``. Within the period ``[t_k, t_{k+1})`` the
plant input is ``u_{k-m-1}`` until ``t_k + f`` and ``u_{k-m}`` after, integrated exactly
(:func:`pmsm_acs_tuner.margins.sample_plant`: ``Ad``, ``Bd`` of
:func:`pmsm_identification.lti.discretize`, ``B1`` the part of ``Bd`` over the first ``f``
of the period). Each sample ``k`` (time ``t_k = k Ts``), for every candidate ``b`` of the
batch::

    y_k      = Cd x_k                                          speed [rad/s]
    u_k      = law(r_k, y_k, Ts; state)                        pmsm_controller.law.step_one
    u_k      <- clip(u_k, u_min, u_max)                        what the DAC can output [V]
    x_{k+1}  = Ad x_k + Bd (u_{k-m} + d_k) + B1 (u_{k-m-1} - u_{k-m})

(no delay: ``x_{k+1} = Ad x_k + Bd (u_k + d_k)``, the same arithmetic as without the delay
line; commands before the first one are 0 V, the plant starts at rest.)

``r_k`` is the reference (a step to ``reference`` at ``t = 0``, default 2 V of speed signal:
20 pi rad/s with the drive profile's ``speed_per_volt``) and ``d_k`` the optional load torque
referred to the drive input::

    d_k = -volts_per_newton_metre * load_torque    for t_k >= load_time, 0 before

(a positive load torque slows the motor as a negative input voltage would). The law is the
very kernel the live controller node runs (same derivative filter, clamp and anti-windup),
called from inside one jitted loop. The loop runs candidate by candidate over the whole
horizon (the candidates are independent, so the order does not change a single bit, and
each candidate's state then stays in registers, its last ``m + 1`` commands in a small ring),
and the step metrics of
:mod:`pmsm_acs_tuner.metrics` are accumulated on the fly, so no trace needs storing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from pmsm_common.drive import DRIVE
from pmsm_common.jit import njit, prange
from pmsm_controller.fuzzy import partition_mask
from pmsm_controller.rules import FuzzyTables, load_rules
from pmsm_identification.lti import (
    CANONICAL_MAX_ORDER,
    DiscreteModel,
    StateSpace,
    as_state_space,
    tf_to_zpk,
    validate_tf,
)

from pmsm_controller import controllers, law

from .margins import SampledPlant, sample_model, sample_plant, split_delay
from .metrics import StepMetrics

__all__ = ['GAIN_NAMES', 'ClosedLoop', 'LoopSpec', 'SimResult', 'validate_model',
           'closed_loop_kernel', 'closed_loop_kernel_parallel']

# The gains the tuner tunes, per controller type (pmsm_controller.controllers).
GAIN_NAMES = {t.name: t.gains for t in controllers.TYPES.values()}

# Accumulator columns of the kernel's per-candidate metrics.
A_T10, A_T90, A_PMAX, A_SETTLE, A_IAE, A_ISE, A_ITAE, A_YLAST, A_FINITE, A_T50 = range(10)
NA = 10


def validate_model(num, den=None):
    """Check that ``num/den`` is a usable drive model (speed per input volt).

    With ``den`` None, ``num`` is a model given as zeros-poles-gain or state space (anything
    :func:`pmsm_identification.lti.as_state_space` takes), checked alike.

    Returns
    -------
    num, den : ndarray
        Normalized (``den[0] = 1``), ``num`` padded to the length of ``den`` (a transfer
        function).
    model : StateSpace
        The model's realization (``den`` None).

    Raises
    ------
    ValueError
        Malformed coefficients, a model that is not strictly proper (a motor's speed does not
        jump with its voltage), unstable or marginally stable poles, or a static gain that is
        not positive (more voltage must mean more speed). The poles of a transfer function of
        order above ``lti.CANONICAL_MAX_ORDER`` are the roots of its scaled polynomial
        (:func:`pmsm_identification.lti.tf_to_zpk`), not of the raw coefficients.
    """
    if den is None:
        try:
            ss = as_state_space(num)
        except TypeError as exc:
            raise ValueError(str(exc)) from None
        if ss.nx == 0 or ss.d != 0.0:
            raise ValueError('model must be strictly proper (no direct feed-through, at least '
                             'one pole)')
        _check_poles(ss.poles())
        gain = ss.dc_gain()
        if not (np.isfinite(gain) and gain > 0.0):
            raise ValueError(f'model static gain must be positive, got {gain!r}')
        return ss
    num, den = validate_tf(num, den)
    if num[0] != 0.0:
        raise ValueError('model must be strictly proper (numerator degree < denominator degree)')
    if den.size - 1 <= CANONICAL_MAX_ORDER:
        _check_poles(np.roots(den))
    else:
        _check_poles(tf_to_zpk(num, den).poles)
    gain = num[-1] / den[-1]
    if not (np.isfinite(gain) and gain > 0.0):
        raise ValueError(f'model static gain must be positive, got {gain!r}')
    return num, den


def _check_poles(poles: np.ndarray) -> None:
    if poles.size and np.max(poles.real) >= 0.0:
        raise ValueError(f'model is not stable: pole(s) {poles[poles.real >= 0].tolist()} '
                         'in the closed right half plane')


@dataclass(frozen=True)
class LoopSpec:
    """The closed-loop experiment a candidate is scored on.

    Attributes
    ----------
    ts : float > 0 [s]
        Controller (and plant) period (default the drive profile's).
    io_delay : float >= 0 [s]
        Delay from the speed sample to the command at the drive (default the drive profile's
        ``timing.io_delay_s``); fractional and whole periods alike, shorter than the horizon.
    horizon : float > 0 [s]
        Simulated time.
    reference : float != 0 [rad/s]
        Reference step applied at t = 0 from rest (default 2 V of speed signal).
    mode : str
        The controller type (pmsm_controller.controllers: 'pid', 'fstpid'); a fuzzy type uses
        the fuzzy tables and the normalizing gains ke, kde.
    u_min, u_max : float [V]
        Command limits (the USB-6008 AO range 0..5 V by default).
    d_filter_tau : float >= 0 [s]
        Derivative filter time constant of the law.
    tracking_tau : float >= 0 [s]
        Back-calculation tracking time constant (0: derived from each candidate's gains).
    anti_windup : {'back_calculation', 'conditional_integration', 'none'}
    derivative_on : {'measurement', 'error'}
    ke : float > 0 [s/rad]
        Error normalizing gain (fstpid), when not tuned.
    kde : float > 0 [s^2/rad]
        Error-rate normalizing gain (fstpid), when not tuned.
    setpoint_weight, d_setpoint_weight : float in [0, 1]
        Setpoint weights b (proportional) and c (derivative on the measurement) of the law.
    tune_setpoint_weight : bool
        b is tuned with the gains (the last of :attr:`gain_names`; ``setpoint_weight`` is then
        only the value a caller uses where no tuned b is given): a two-degree-of-freedom PID,
        the reference step shaped apart from the load's. The feedback loop, hence every
        margin, does not depend on b.
    i_deadband : float >= 0 [rad/s]
        Integration dead-band of the law.
    i_min, i_max : float [V], may be infinite
        Integral-term clamp of the law (default +-(u_max - u_min) of the default range).
    load_time : float [s]
        Instant of the load-torque step (< 0: no load step).
    load_torque : float [N m]
        Load torque after the step.
    volts_per_newton_metre : float >= 0 [V/(N m)]
        Load torque referred to the drive input. Default ``DRIVE.load_gain``, the gain the
        sim_plant derives for the nominal model: ``1 / (B G0)`` with the viscous damping of
        motor and gear ``B = B_m + B_g / N^2 = 0.04627 N m s/rad`` (paper Table 3) and the
        model's static gain ``G0`` [rad/s per V] (the values for the default profile:
        doc/plant.md).
    band : float in (0, 1)
        Settling band relative to the step.
    """

    ts: float = DRIVE.ts
    io_delay: float = DRIVE.timing.io_delay_s
    horizon: float = 1.0
    reference: float = 2.0 * DRIVE.speed_per_volt
    mode: str = controllers.DEFAULT
    u_min: float = law.DEFAULTS['u_min']
    u_max: float = law.DEFAULTS['u_max']
    d_filter_tau: float = law.DEFAULTS['d_filter_tau']
    tracking_tau: float = law.DEFAULTS['tracking_tau']
    anti_windup: str = 'back_calculation'
    derivative_on: str = 'measurement'
    ke: float = law.DEFAULTS['ke']
    kde: float = law.DEFAULTS['kde']
    setpoint_weight: float = law.DEFAULTS['setpoint_weight']
    d_setpoint_weight: float = law.DEFAULTS['d_setpoint_weight']
    tune_setpoint_weight: bool = False
    i_deadband: float = law.DEFAULTS['i_deadband']
    i_min: float = -(law.DEFAULTS['u_max'] - law.DEFAULTS['u_min'])
    i_max: float = law.DEFAULTS['u_max'] - law.DEFAULTS['u_min']
    load_time: float = -1.0
    load_torque: float = 0.0
    volts_per_newton_metre: float = DRIVE.load_gain
    band: float = 0.02

    def __post_init__(self) -> None:
        strings = {'mode': tuple(GAIN_NAMES), 'anti_windup': tuple(law.ANTI_WINDUPS),
                   'derivative_on': tuple(law.DERIVS)}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == 'tune_setpoint_weight':
                if not isinstance(v, bool):
                    raise ValueError(f'{f.name} must be true or false, got {v!r}')
                continue
            if f.name in strings:
                if v not in strings[f.name]:
                    raise ValueError(f'{f.name} must be one of {strings[f.name]}, got {v!r}')
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) or f.name in ('i_min', 'i_max') and math.isinf(v)):
                raise ValueError(f'{f.name} must be a finite number, got {v!r}')
        if self.ts <= 0:
            raise ValueError(f'ts must be > 0 [s], got {self.ts!r}')
        if self.io_delay < 0:
            raise ValueError(f'io_delay must be >= 0 [s], got {self.io_delay!r}')
        if self.io_delay >= self.horizon:
            raise ValueError(f'io_delay ({self.io_delay!r} s) must be shorter than the '
                             f'horizon ({self.horizon!r} s)')
        if self.horizon < 10 * self.ts:
            raise ValueError(f'horizon must cover at least 10 periods, got {self.horizon!r} s')
        if self.horizon / self.ts > 1e7:
            raise ValueError('horizon / ts must be at most 1e7 samples')
        if self.reference == 0:
            raise ValueError('reference must be non-zero [rad/s]')
        if not self.u_min < self.u_max:
            raise ValueError(f'u_min must be < u_max, got {self.u_min!r}, {self.u_max!r}')
        for name in ('d_filter_tau', 'volts_per_newton_metre', 'tracking_tau', 'i_deadband'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)!r}')
        for name in ('setpoint_weight', 'd_setpoint_weight'):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f'{name} must be in [0, 1], got {getattr(self, name)!r}')
        if not (self.i_min <= self.i_max and self.i_min < math.inf and self.i_max > -math.inf):
            raise ValueError(f'need i_min <= i_max (not both infinite the same way), got '
                             f'{self.i_min!r}, {self.i_max!r}')
        for name in ('ke', 'kde'):
            if getattr(self, name) <= 0:
                raise ValueError(f'{name} must be > 0, got {getattr(self, name)!r}')
        if not 0 < self.band < 1:
            raise ValueError(f'band must be in (0, 1), got {self.band!r}')

    @classmethod
    def from_profile(cls, profile, **overrides) -> LoopSpec:
        """The loop of a drive profile (:class:`pmsm_common.drive.DriveProfile`): its period,
        I/O delay, command limits (and the integral clamp +-(u_max - u_min)), the 2 V reference
        of its speed signal and its load gain; ``overrides`` (field names) on top."""
        span = profile.u_max - profile.u_min
        kw = {'ts': profile.ts, 'io_delay': profile.timing.io_delay_s,
              'reference': 2.0 * profile.speed_per_volt, 'u_min': profile.u_min,
              'u_max': profile.u_max, 'i_min': -span, 'i_max': span,
              'volts_per_newton_metre': profile.load_gain}
        unknown = sorted(set(overrides) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f'LoopSpec has no field {unknown[0]!r}')
        kw.update(overrides)
        return cls(**kw)

    @property
    def n_samples(self) -> int:
        return int(round(self.horizon / self.ts))

    @property
    def delay_periods(self) -> tuple[int, float]:
        """``io_delay = m ts + f``: ``(m, f)`` (:func:`pmsm_acs_tuner.margins.split_delay`)."""
        return split_delay(self.io_delay, self.ts)

    @property
    def gain_names(self) -> tuple[str, ...]:
        """What a candidate sets: the type's gains, then ``setpoint_weight`` when tuned."""
        extra = (controllers.SETPOINT_WEIGHT.name,) if self.tune_setpoint_weight else ()
        return GAIN_NAMES[self.mode] + extra


@dataclass(frozen=True)
class SimResult:
    """A batch of simulated step responses.

    Attributes
    ----------
    metrics : StepMetrics
    t : ndarray (N,) [s]
    y : ndarray (B, N) [rad/s] or None
        Speed (when recorded).
    u : ndarray (B, N) [V] or None
        Command of each sample, clamped (when recorded); it reaches the plant
        ``io_delay`` later.
    """

    metrics: StepMetrics
    t: np.ndarray
    y: np.ndarray | None = None
    u: np.ndarray | None = None


@njit(error_model='numpy', inline='always')
def _candidate(b, ad, bb, cd, params, opts, in_mf, out_mf, rules, r, dist, ts, r_final, y0,
               band, k_exit, x, state, acc, y_out, u_out, part, t, xl, xn, ring, h, xs,
               res, fuzzy) -> None:
    # One candidate over the whole horizon; its plant state lives in ``xl`` / ``xn``, its law
    # state in ``state[b]`` (one contiguous row), metrics in locals. ``bb`` holds Bd and B1
    # (rows); with a delay of ``nd`` whole periods the last nd + 1 commands are in ``ring``
    # (u_{k-nd-1} at ``pos``). At most 30 arguments: CPython passes more as a tuple, which
    # numba cannot inline.
    n = r.shape[0]
    nx = ad.shape[0]
    nr = ring.shape[0]
    nd = nr - 1
    for i in range(nr):
        ring[i] = 0.0
    pos = 0
    uprev = 0.0
    frac = False
    for i in range(nx):
        if bb[1, i] != 0.0:
            frac = True
    record = y_out.shape[0] == params.shape[0]
    amp = r_final - y0
    lim = band * abs(amp)
    inf = np.inf
    p = params[b]
    o = opts[b]
    s = state[b]
    umin = p[law.P_UMIN]
    umax = p[law.P_UMAX]
    a, g = law.law_coefficients(p, ts)
    for i in range(nx):
        xl[i] = x[b, i]
    t10 = inf
    t50 = inf
    t90 = inf
    pprev = 0.0
    pmax = -inf
    settle = 0.0
    dprev = 0.0
    was_out = False
    iae = 0.0
    ise = 0.0
    itae = 0.0
    y = 0.0
    status = 1.0
    kend = n
    for k in range(n):
        y = 0.0
        for i in range(nx):
            y += cd[i] * xl[i]
        if not np.isfinite(y):
            status = 0.0
            kend = k
            break
        u = law.law_core(p, o, in_mf, out_mf, rules, r[k], y, ts, a, g, s, t, h, xs, res,
                         part, fuzzy, False)
        if u < umin:
            u = umin
        elif u > umax:
            u = umax
        if record:
            y_out[b, k] = y
            u_out[b, k] = u
        # The command reaching the plant in this period: u_{k-nd} from t_k + f on, u_{k-nd-1}
        # before.
        if nd == 0:
            unew = u
            uold = uprev
            uprev = u
        else:
            uold = ring[pos]
            nxt = pos + 1
            if nxt == nr:
                nxt = 0
            unew = ring[nxt]
            ring[pos] = u
            pos = nxt
        v = unew + dist[k]
        if frac:
            du = uold - unew
            for i in range(nx):
                acc_i = bb[0, i] * v + bb[1, i] * du
                for j in range(nx):
                    acc_i += ad[i, j] * xl[j]
                xn[i] = acc_i
        else:
            for i in range(nx):
                acc_i = bb[0, i] * v
                for j in range(nx):
                    acc_i += ad[i, j] * xl[j]
                xn[i] = acc_i
        for i in range(nx):
            xl[i] = xn[i]
        # Step metrics of y_k (same definitions as metrics.step_metrics).
        pk = (y - y0) / amp
        if t10 == inf and pk >= 0.1:
            t10 = 0.0 if k == 0 else (k - 1 + (0.1 - pprev) / (pk - pprev)) * ts
        if t50 == inf and pk >= 0.5:
            t50 = 0.0 if k == 0 else (k - 1 + (0.5 - pprev) / (pk - pprev)) * ts
        if t90 == inf and pk >= 0.9:
            t90 = 0.0 if k == 0 else (k - 1 + (0.9 - pprev) / (pk - pprev)) * ts
        if pk > pmax:
            pmax = pk
        pprev = pk
        ae = abs(r_final - y)
        d = ae - lim
        if d >= 0.0:
            was_out = True
            if k >= k_exit:
                # Outside the band this late: the settling time is >= k ts, the candidate
                # cannot count as settled; stop here.
                status = 2.0
                kend = k + 1
                break
        elif was_out:
            settle = (k - 1 + dprev / (dprev - d)) * ts
            was_out = False
        dprev = d
        iae += ae
        ise += ae * ae
        itae += k * ts * ae
    if record:
        for k2 in range(kend, n):
            y_out[b, k2] = np.nan
            u_out[b, k2] = np.nan
    for i in range(nx):
        x[b, i] = xl[i]
    acc[b, A_T10] = t10
    acc[b, A_T90] = t90
    acc[b, A_T50] = t50
    acc[b, A_PMAX] = pmax
    acc[b, A_SETTLE] = inf if was_out else settle
    acc[b, A_IAE] = iae * ts
    acc[b, A_ISE] = ise * ts
    acc[b, A_ITAE] = itae * ts
    acc[b, A_YLAST] = y
    acc[b, A_FINITE] = status


@njit(error_model='numpy', inline='always')
def _dispatch(b, ad, bb, cd, params, opts, in_mf, out_mf, rules, r, dist, ts, r_final, y0,
              band, k_exit, x, state, acc, y_out, u_out, part, t, xl, xn, ring, h, xs,
              res) -> None:
    # A PID candidate runs the law compiled without its fuzzy branch (law_core fuzzy=False:
    # the same arithmetic; the branch cannot be taken in mode pid).
    if law.uses_fuzzy(opts[b, law.O_MODE]):
        _candidate(b, ad, bb, cd, params, opts, in_mf, out_mf, rules, r, dist, ts, r_final,
                   y0, band, k_exit, x, state, acc, y_out, u_out, part, t, xl, xn, ring, h, xs,
                   res, True)
    else:
        _candidate(b, ad, bb, cd, params, opts, in_mf, out_mf, rules, r, dist, ts, r_final,
                   y0, band, k_exit, x, state, acc, y_out, u_out, part, t, xl, xn, ring, h, xs,
                   res, False)


@njit(error_model='numpy')
def closed_loop_kernel(ad, bd, b1, nd, cd, params, opts, in_mf, out_mf, rules, r, dist, ts,
                       r_final, y0, band, k_exit, x, state, acc, y_out, u_out) -> None:
    """The closed loop for a batch, in place, candidate after candidate on one core.

    Parameters
    ----------
    ad, bd, b1, cd : (nx, nx), (nx,), (nx,), (nx,)
        Discrete plant (strictly proper) and the input vector of the fractional delay
        (:class:`pmsm_acs_tuner.margins.SampledPlant`).
        ``b1`` all zero: no fractional delay (the loop then skips it, the same arithmetic as
        a plant without delay).
    nd : int >= 0
        Whole periods of the I/O delay.
    params, opts : (B, NP), (B, NO)
        Law parameters and options (pmsm_controller.law).
    in_mf, out_mf, rules
        Fuzzy tables (pmsm_controller.rules.FuzzyTables).
    r, dist : (N,)
        Reference [rad/s] and input disturbance [V] per sample.
    ts : float [s]
    r_final, y0, band : float
        Metrics reference, initial value and settling band (relative).
    k_exit : int
        From this sample on, a sample outside the band ends the candidate (status 2 in
        ``acc[:, A_FINITE]``, its other accumulators partial); ``N`` or more: never.
    x : (B, nx)
        Plant state, advanced in place.
    state : (B, NS)
        Law state, advanced in place.
    acc : (B, NA)
        Out: metric accumulators (A_* columns); A_FINITE is 1 (ran to the end), 0 (the
        output became non-finite) or 2 (ended early outside the band).
    y_out, u_out : (B, N) or (0, 0)
        Out: speed and command (clamped), when their first dimension is B (NaN after an early
        end).
    """
    nx = ad.shape[0]
    part = partition_mask(out_mf)
    bb = np.empty((2, nx))
    for i in range(nx):
        bb[0, i] = bd[i]
        bb[1, i] = b1[i]
    for b in range(params.shape[0]):
        # Fresh scratch per candidate (not per sample): the compiler then knows it aliases
        # nothing else and keeps it out of memory; measured about 2x faster than shared
        # scratch.
        t = np.empty(law.NT)
        xl = np.empty(nx)
        xn = np.empty(nx)
        ring = np.empty(nd + 1)
        h, xs, res = law.make_scratch_jit()
        _dispatch(b, ad, bb, cd, params, opts, in_mf, out_mf, rules, r, dist, ts, r_final,
                  y0, band, k_exit, x, state, acc, y_out, u_out, part, t, xl, xn, ring, h, xs,
                  res)


@njit(error_model='numpy', parallel=True)
def closed_loop_kernel_parallel(ad, bd, b1, nd, cd, params, opts, in_mf, out_mf, rules, r,
                                dist, ts, r_final, y0, band, k_exit, x, state, acc, y_out,
                                u_out) -> None:
    """:func:`closed_loop_kernel` with the candidates spread over numba's threads
    (``numba.prange``); each candidate is computed exactly as in the serial kernel.

    Also the faster one on ONE thread: numba compiles a prange body with its arrays marked
    as not aliasing each other (they do not: params, state, x, acc are separate arrays), so
    the law's parameters and state need not be reloaded after every store; measured about
    2x faster than :func:`closed_loop_kernel` (doc/tuner.md)."""
    nx = ad.shape[0]
    part = partition_mask(out_mf)
    bb = np.empty((2, nx))
    for i in range(nx):
        bb[0, i] = bd[i]
        bb[1, i] = b1[i]
    for b in prange(params.shape[0]):
        t = np.empty(law.NT)
        xl = np.empty(nx)
        xn = np.empty(nx)
        ring = np.empty(nd + 1)
        h, xs, res = law.make_scratch_jit()
        _dispatch(b, ad, bb, cd, params, opts, in_mf, out_mf, rules, r, dist, ts, r_final,
                  y0, band, k_exit, x, state, acc, y_out, u_out, part, t, xl, xn, ring, h, xs,
                  res)


def _metrics_from_acc(acc: np.ndarray, r_final: float, y0: float) -> StepMetrics:
    amp = abs(r_final - y0)
    with np.errstate(invalid='ignore'):     # inf - inf: never reached 10 % (set below)
        rise = acc[:, A_T90] - acc[:, A_T10]
    rise[~np.isfinite(acc[:, A_T90])] = np.inf
    ess = np.abs(r_final - acc[:, A_YLAST])
    m = StepMetrics(rise_time=rise,
                    overshoot_percent=100.0 * np.maximum(0.0, acc[:, A_PMAX] - 1.0),
                    settling_time=acc[:, A_SETTLE].copy(), steady_state_error=ess,
                    steady_state_error_percent=100.0 * ess / amp, iae=acc[:, A_IAE].copy(),
                    ise=acc[:, A_ISE].copy(), itae=acc[:, A_ITAE].copy(),
                    delay_time=acc[:, A_T50].copy())
    bad = acc[:, A_FINITE] != 1.0
    if bad.any():
        for a in m.as_arrays().values():
            a[bad] = np.inf
    return m


class ClosedLoop:
    """The loop a candidate gain set is scored on: ``model`` + law + :class:`LoopSpec`.

    Parameters
    ----------
    num, den : sequence of float
        Identified model in topic units [rad/s per V] (see :func:`validate_model`). With
        ``den`` None, ``num`` is the model as zeros-poles-gain or state space
        (:class:`pmsm_identification.lti.Zpk`, :class:`~pmsm_identification.lti.StateSpace`
        or a tuple), sampled in its own coordinates.
    spec : LoopSpec
    tables : FuzzyTables, optional
        Fuzzy rule base for mode 'fstpid' (default: pmsm_controller's default rules).

    Attributes
    ----------
    continuous : StateSpace
        The continuous realization the loop samples (:func:`pmsm_identification.lti.
        tf_realization` of a transfer function).
    num, den : ndarray
        The transfer function (computed from the zeros and poles of a model given otherwise;
        for display).
    given_as_tf : bool
        The model came as ``num/den``.
    """

    def __init__(self, num, den=None, spec: LoopSpec = LoopSpec(),
                 tables: FuzzyTables | None = None) -> None:
        self.given_as_tf = den is not None
        if self.given_as_tf:
            self.num, self.den = validate_model(num, den)
            self.plant: SampledPlant = sample_plant(self.num, self.den, spec.ts, spec.io_delay)
        else:
            self.plant = sample_model(validate_model(num), spec.ts, spec.io_delay)
            self.num, self.den = self.plant.model.num, self.plant.model.den
        self.continuous: StateSpace = self.plant.model.continuous
        self.spec = spec
        self.tables = tables if tables is not None else load_rules()
        self.model: DiscreteModel = self.plant.model
        n = spec.n_samples
        self.t = np.arange(n) * spec.ts
        self.r = np.full(n, float(spec.reference))
        self.dist = np.zeros(n)
        if spec.load_time >= 0.0:
            self.dist[self.t >= spec.load_time - 1e-12] = (
                -spec.volts_per_newton_metre * spec.load_torque)
        self._opts1 = law.pack_options(mode=spec.mode, derivative_on=spec.derivative_on,
                                       anti_windup=spec.anti_windup, batch=1)

    def model_summary(self) -> dict:
        """The model as JSON-ready lists: ``num``, ``den``, ``order``, and for a model not
        given as ``num/den`` its ``zeros`` and ``poles`` (``[re, im]`` pairs) and ``gain``."""
        out = {'num': [float(v) for v in self.num], 'den': [float(v) for v in self.den],
               'order': int(self.continuous.nx)}
        if not self.given_as_tf:
            zpk = self.continuous.zpk()
            out.update({'zeros': [[float(z.real), float(z.imag)] for z in zpk.zeros],
                        'poles': [[float(p.real), float(p.imag)] for p in zpk.poles],
                        'gain': float(zpk.gain)})
        return out

    @property
    def gain_names(self) -> tuple[str, ...]:
        return self.spec.gain_names

    def pack(self, gains) -> np.ndarray:
        """Law parameters ``(B, NP)`` for gains ``(B, G)`` (columns :attr:`gain_names`)."""
        g = np.atleast_2d(np.asarray(gains, dtype=float))
        names = self.gain_names
        if g.ndim != 2 or g.shape[1] != len(names):
            raise ValueError(f'gains must have shape (B, {len(names)}) for {names}, '
                             f'got {np.shape(gains)}')
        sp = self.spec
        cols = dict(zip(names, g.T, strict=True))
        # a gain the target does not tune: the loop's value (ke, kde), else its default
        gains = {n: cols[n] if n in cols else getattr(sp, n, gain.default)
                 for n, gain in controllers.GAINS.items()}
        b = cols.get(controllers.SETPOINT_WEIGHT.name, sp.setpoint_weight)
        return law.pack_params(**gains, u_min=sp.u_min, u_max=sp.u_max,
                               d_filter_tau=sp.d_filter_tau, tracking_tau=sp.tracking_tau,
                               i_min=sp.i_min, i_max=sp.i_max,
                               setpoint_weight=b,
                               d_setpoint_weight=sp.d_setpoint_weight,
                               i_deadband=sp.i_deadband, batch=g.shape[0])

    def exit_sample(self, hold: float) -> int:
        """First sample ``k`` with ``k Ts > (1 - hold) T_h`` (``T_h`` the time of the last
        sample): a response outside the band there settles later than the cost allows."""
        if not 0.0 <= hold < 1.0:
            raise ValueError(f'hold must be in [0, 1), got {hold!r}')
        late = self.t > (1.0 - hold) * float(self.t[-1])
        return int(np.argmax(late)) if late.any() else self.t.size

    def simulate(self, gains, record: bool = False, exit_hold: float | None = None,
                 threads: int = 1) -> SimResult:
        """Simulate the step for a batch of gains ``(B, G)`` with the jitted loop.

        Parameters
        ----------
        gains : array_like (B, G)
            Columns :attr:`gain_names`.
        record : bool
            Also return the traces ``y`` and ``u``.
        exit_hold : float in [0, 1), optional
            Early end: a candidate still outside the settling band after
            ``(1 - exit_hold)`` of the horizon stops there and gets infinite metrics (it
            scores worst under a cost with ``hold = exit_hold``, see
            :func:`pmsm_acs_tuner.cost.cost`); every other candidate is unchanged, bit for
            bit. Default: run every candidate to the end.
        threads : int >= 0
            Threads the candidates are spread over (``numba.prange``, at most
            ``numba.config.NUMBA_NUM_THREADS``); 1 (default): one core. 0: the plain serial
            kernel :func:`closed_loop_kernel` (same results, bit for bit; slower, see
            doc/tuner.md).
        """
        params = law.kernel_array(self.pack(gains))
        nb = params.shape[0]
        opts = law.kernel_array(np.broadcast_to(self._opts1, (nb, law.NO)), np.int64)
        m = self.model
        x = m.initial_state(nb)
        state = law.init_state(nb)
        acc = np.empty((nb, NA))
        n = self.t.size
        k_exit = n if exit_hold is None else self.exit_sample(exit_hold)
        y_out = np.empty((nb, n)) if record else np.empty((0, 0))
        u_out = np.empty((nb, n)) if record else np.empty((0, 0))
        tb = self.tables
        p = self.plant
        args = (m.ad, m.bd, p.b1, p.whole, m.cd, params, opts, tb.in_mf,
                tb.out_mf, tb.rules, self.r, self.dist, m.ts, float(self.spec.reference), 0.0,
                self.spec.band, k_exit, x, state, acc, y_out, u_out)
        threads = int(threads)
        if threads < 0:
            raise ValueError(f'threads must be >= 0, got {threads}')
        if threads == 0:
            closed_loop_kernel(*args)
        else:
            import numba

            # numba's thread count is per calling thread: set it for this call only.
            before = numba.get_num_threads()
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            try:
                closed_loop_kernel_parallel(*args)
            finally:
                numba.set_num_threads(before)
        return SimResult(metrics=_metrics_from_acc(acc, float(self.spec.reference), 0.0),
                         t=self.t, y=y_out if record else None, u=u_out if record else None)

    def simulate_numpy(self, gains) -> SimResult:
        """The same loop in plain numpy (``law.step_numpy``, vectorized over the batch, a Python
        loop over time): the baseline the jitted loop is measured against."""
        from .metrics import step_metrics

        params = law.kernel_array(self.pack(gains))
        nb = params.shape[0]
        opts = law.kernel_array(np.broadcast_to(self._opts1, (nb, law.NO)), np.int64)
        m = self.model
        x = m.initial_state(nb)
        state = law.init_state(nb)
        n = self.t.size
        y_out = np.empty((nb, n))
        u_out = np.empty((nb, n))
        adt = m.ad.T
        umin, umax = self.spec.u_min, self.spec.u_max
        p = self.plant
        past = np.zeros((nb, p.whole + 1))      # u_{k-m-1} .. u_{k-1}
        for k in range(n):
            y = x @ m.cd
            u, state, _ = law.step_numpy(params, opts, self.tables, self.r[k], y, m.ts, state)
            u = np.clip(u, umin, umax)
            y_out[:, k] = y
            u_out[:, k] = u
            past = np.concatenate([past, u[:, None]], axis=1)
            uold, unew = past[:, 0], past[:, 1]
            past = past[:, 1:]
            x = x @ adt + (unew + self.dist[k])[:, None] * m.bd
            if p.frac > 0.0:
                x = x + (uold - unew)[:, None] * p.b1
        met = step_metrics(y_out, float(self.spec.reference), m.ts, band=self.spec.band)
        return SimResult(metrics=met, t=self.t, y=y_out, u=u_out)
