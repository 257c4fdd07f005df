"""The speed control law: discrete PID and FSTOPID (fuzzy self-tuned PID, eq. 7), batched.

One law, any batch size: the law is written once as ``pmsm_common.jit.njit`` kernels that
work IN PLACE on float64 arrays with a leading batch axis. The live node runs batch 1 (through
:class:`pmsm_controller.speed_controller.SpeedController`, which also serves the replay), the
ACS tuner runs a colony inside its own jitted closed loop, the replay check runs a recorded
trace.

API (what other packages need; see ``__all__``)
-----------------------------------------------
Arrays, B = batch size::

    params : (B, NP) float64   gains, limits, filter and tracking constants, setpoint weights,
                               integration dead-band          (build with pack_params)
    opts   : (B, NO) int64     mode (pmsm_controller.controllers codes), derivative form,
                               anti-windup strategy           (build with pack_options)
    tables : FuzzyTables       in_mf (2,7,3), out_mf (3,7,3), rules (3,7,7) int64, shared
                               by the batch (pmsm_controller.rules.load_rules())
    state  : (B, NS) float64   integral term, filter states, last output, last mode and gains
                               (init_state, track_output, reset_state; never written by hand)
    terms  : (B, NT) float64   per-sample outputs, names in TERM_NAMES (written by the kernels)

Python level, explicit state in and out (``lfilter(zi=)`` style; inputs are not modified),
one return order::

    params = pack_params(kp=np.array([...]), ki=..., kd=..., u_min=0.0, u_max=5.0, ...)
    opts = pack_options(mode='fstpid', derivative_on='measurement',
                        anti_windup='back_calculation', batch=B)
    tables = load_rules()                      # default rule base
    state = init_state(B)
    u, state, terms = step(params, opts, tables, r, y, dt, state)        # r, y (B,)
    u, state, terms = run_trace(params, opts, tables, r, y, dt, state)   # r, y (B, N) traces

Inside other jitted code (no allocation per sample, everything in place)::

    step_kernel(params, opts, in_mf, out_mf, rules, r, y, dt, state, terms)   # r, y, dt (B,)
    # or, per batch element b, with scratch (h, xs, res) = make_scratch():
    u = step_one(params[b], opts[b], in_mf, out_mf, rules, r_b, y_b, dt_b, state[b],
                 terms[b], h, xs, res)

``step_numpy`` is the same law in plain vectorized numpy (benchmark baseline; the tests check
that both agree).

The law (sample k, period dt_k > 0 passed in; nothing reads a clock)
--------------------------------------------------------------------
Error, weighted error of the proportional term and differentiated signal (setpoint weights
b and c; derivative on the measurement by default, so a reference step gives no derivative
kick; or on the error, the paper's form, which is c = 1)::

    e_k  = r_k - y_k
    ep_k = b r_k - y_k                  (b = 1: the error; b = 0: proportional on measurement)
    s_k  = c r_k - y_k  (DERIV_MEAS, c = 0 by default: -y_k)   or   e_k  (DERIV_ERROR)

First-order derivative filter ``1 / (Tf s + 1)`` (backward Euler; Tf = 0: no filter) of the
raw difference quotient, and the same filter on the error rate used by the fuzzy tuner::

    a_k    = dt_k / (Tf + dt_k)
    df_k   = df_{k-1} + a_k ((s_k - s_{k-1}) / dt_k - df_{k-1})      (0 on the first sample;
             df_{k-1} held on a sample where c or the derivative form changed: no kick)
    de_k   = de_{k-1} + a_k ((e_k - e_{k-1}) / dt_k - de_{k-1})

Gains: plain PID uses (Kp, Ki, Kd); FSTOPID (eq. 7) multiplies them each sample by the fuzzy
multipliers of (e_k, de_k) (see pmsm_controller.fuzzy)::

    Kp2 = Kp Kp1(E, DE),  Ki2 = Ki Ki1(E, DE),  Kd2 = Kd Kd1(E, DE),
    E = clip(Ke e_k, -1, 1),  DE = clip(Kde de_k, -1, 1)

Output scaling of the fuzzy multipliers (``kp1_scale``, ``ki1_scale``, ``kd1_scale``: s in
[0, 1]): each multiplier's output sets, universe included, are mapped affinely about 1,
``x -> 1 + s (x - 1)`` (the default universe [0, 2] of Kp1 becomes [1 - s, 1 + s]). The
centroid follows the same map exactly, so the law computes ``K_o1 = 1 + s (K_o1' - 1)`` from the
rules file's multiplier ``K_o1'``; s = 1 is the rules file itself (computed as it is), smaller
s moves FSTOPID towards the plain PID, and a multiplier that is 1 at E = DE = 0 stays 1 there.
s = 0 is the plain PID exactly: the multiplier is 1.0 (``1 + 0 (K' - 1)``, K' finite), so
FSTOPID with the three scales at 0 gives the PID's output bit for bit, sample by sample (the
fuzzy family contains the PID).

Terms, output and clamp (I is the integral TERM in volts, accumulated from past samples)::

    P_k = Kp2 ep_k,   D_k = Kd2 df_k,   v_k = P_k + I_k + D_k
    u_k = clip(v_k, u_min, u_max),     sat_k = sign(v_k - u_k)

Integral update and anti-windup (integration dead-band e_db >= 0: ``ei_k = 0`` when
``|e_k| <= e_db``, else ``e_k``; e_db = 0: no band), then the integral clamp
``[i_min, i_max]`` (either side may be infinite: one-sided or no clamp)::

    none:                     I_{k+1} = I_k + Ki2 ei_k dt_k
    back_calculation:         I_{k+1} = I_k + Ki2 ei_k dt_k + min(dt_k / Tt, 1) (u_k - v_k)
    conditional_integration:  I_{k+1} = I_k  if sat_k * Ki2 ei_k > 0  else  I_k + Ki2 ei_k dt_k
    Ki = 0 (no integral action):  I_{k+1} = I_k   (any strategy: nothing integrates, nothing
                                                   tracks; the term stays where it is)
    I_{k+1} = clip(I_{k+1}, i_min + o_k, i_max + o_k),   o_k = Kp (1 - b) r_k

The clamp is centred on ``o_k``: with b < 1 the P term leaves ``Kp (1 - b) r`` of the output at
the reference to the integral (at y = r: ``u = I - Kp (1 - b) r``), so I must reach
``u + o_k`` for the output to reach ``u``; a clamp about 0 would cap the speed the loop can
hold (b = 0.09, Kp = 0.029 and a 3 V reference of 94 rad/s need I = 6.3 V: with the default
clamp of 5 V the speed stalled at 78 % of the reference). b = 1: ``o_k = 0``, the clamp as
given.

Tt = 0 given to ``pack_params`` means "derived from the gains" (control_toolbox's rule):
``Tt = sqrt(Kd / Ki)`` if Kd > 0, else ``Kp / Ki`` (base gains; Ki = 0: no tracking).

Because the state holds the integral term (not the integral of the error), a new Ki changes
only future increments: the output does not jump (this is the "rescaled integral state").

Bumpless transfer: when the mode changes (off -> pid, pid <-> fstpid) or the base Kp, Kd or
the weight b changes, the integral term is re-initialized so that the output continues from
the last one (only with integral action, Ki > 0: without it nothing could remove the
offset, so the output moves to P + I + D at once)::

    I_k = clip(u_{k-1} - P_k - D_k, i_min + o_k, i_max + o_k)

Mode off computes nothing and outputs ``u_{k-1}`` (held, or what ``track_output`` set), but
keeps the derivative history so that re-enabling gives no kick. ``track_output`` on any
state (a fresh one included) makes the next active sample start from the given output.

Bad samples: ``dt_k = 0`` holds the output (status ST_HOLD); ``dt_k < 0``, a non-finite
r, y or dt, or a finite sample so large that the law overflows (non-finite v, I or filter
state) leaves the state untouched and reports ST_REJECT with the held output. The output is
always inside [u_min, u_max].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pmsm_common.drive import DRIVE
from pmsm_common.jit import njit

from pmsm_controller.controllers import GAINS, MODE_FSTPID, MODE_OFF, MODES
from pmsm_controller.fuzzy import NSETS, SCRATCH_BREAKS, fuzzy_eval_mask, partition_mask

__all__ = [
    'NP', 'NO', 'NS', 'NT', 'O_MODE', 'P_UMIN', 'P_UMAX', 'DERIVS', 'ANTI_WINDUPS',
    'TERM_NAMES', 'DEFAULTS', 'LawResult',
    'pack_params', 'derived_tracking_tau', 'pack_options', 'init_state', 'track_output',
    'reset_state',
    'make_scratch', 'make_scratch_jit', 'uses_fuzzy', 'law_coefficients', 'law_core',
    'step_one', 'step_kernel', 'trace_kernel', 'step', 'run_trace', 'step_numpy', 'kernel_array',
]

# -- params columns ------------------------------------------------------------------------
(P_KP, P_KI, P_KD, P_UMIN, P_UMAX, P_TF, P_TT, P_IMIN, P_IMAX, P_KE, P_KDE, P_B, P_C,
 P_IDB, P_SKP, P_SKI, P_SKD) = range(17)
NP = 17
# -- integer options -----------------------------------------------------------------------
O_MODE, O_DERIV, O_AW = range(3)
NO = 3
# Mode codes come from the registry of controller types (pmsm_controller.controllers).
DERIV_MEAS, DERIV_ERROR = 0, 1
DERIVS = {'measurement': DERIV_MEAS, 'error': DERIV_ERROR}
AW_NONE, AW_BACK_CALC, AW_CONDITIONAL = 0, 1, 2
ANTI_WINDUPS = {'none': AW_NONE, 'back_calculation': AW_BACK_CALC,
                'conditional_integration': AW_CONDITIONAL}
# -- state columns -------------------------------------------------------------------------
S_I, S_DF, S_DPREV, S_EPREV, S_EF, S_U, S_INIT, S_MODE, S_KP, S_KD, S_B, S_C = range(12)
NS = 12
# -- terms (per-sample outputs) ------------------------------------------------------------
(T_U, T_E, T_P, T_I, T_D, T_KP, T_KI, T_KD, T_SAT, T_STATUS, T_KP1, T_KI1, T_KD1,
 T_DE) = range(14)
NT = 14
TERM_NAMES = ('u', 'error', 'p', 'i', 'd', 'kp_eff', 'ki_eff', 'kd_eff', 'saturated',
              'status', 'kp1', 'ki1', 'kd1', 'derror')
ST_OK, ST_HOLD, ST_REJECT, ST_OFF = 0, 1, 2, 3

DEFAULTS = {
    'u_min': DRIVE.u_min,    # V, the drive profile's DAC range
    'u_max': DRIVE.u_max,    # V
    'd_filter_tau': 0.002,   # s, derivative filter time constant (0 = unfiltered)
    'tracking_tau': 0.02,    # s, back-calculation tracking time constant (0: from the gains)
    'i_min': None,           # V, integral-term clamp (None: -(u_max - u_min); -inf: none)
    'i_max': None,           # V, (None: u_max - u_min; inf: none)
    'ke': GAINS['ke'].default,     # s/rad
    'kde': GAINS['kde'].default,   # s^2/rad
    'setpoint_weight': 1.0,        # b of the proportional term (0: P on the measurement)
    'd_setpoint_weight': 0.0,      # c of the derivative term (0: D on the measurement)
    'i_deadband': 0.0,             # rad/s, no integration while |e| <= this (0: none)
    'kp1_scale': GAINS['kp1_scale'].default,   # output scaling of the fuzzy Kp1 (1: as is)
    'ki1_scale': GAINS['ki1_scale'].default,
    'kd1_scale': GAINS['kd1_scale'].default,
}


class LawResult(NamedTuple):
    """What :func:`step` and :func:`run_trace` return (unpacks as ``u, state, terms``)."""

    u: np.ndarray        # (B,) or (B, N) [V]
    state: np.ndarray    # (B, NS), after the last sample
    terms: np.ndarray    # (B, NT) or (B, N, NT), columns TERM_NAMES


def _col(name: str, v, batch: int, allow_inf: bool = False) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim > 1:
        raise ValueError(f'{name}: must be a scalar or 1-D (batch,), got shape {a.shape}')
    try:
        a = np.broadcast_to(a, (batch,))
    except ValueError:
        raise ValueError(f'{name}: length {a.size} does not match batch {batch}') from None
    bad = np.isnan(a) if allow_inf else ~np.isfinite(a)
    if np.any(bad):
        raise ValueError(f'{name}: must be {"a number" if allow_inf else "finite"}')
    return a


def derived_tracking_tau(kp, ki, kd) -> np.ndarray:
    """The back-calculation time constant derived from the gains (control_toolbox's rule).

    ``Tt = sqrt(Kd / Ki)`` where Kd > 0, else ``Kp / Ki``; ``inf`` where Ki = 0 (no integral
    action, nothing to track) [s].
    """
    kp, ki, kd = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (kp, ki, kd)))
    with np.errstate(divide='ignore', invalid='ignore'):
        tt = np.where(kd > 0.0, np.sqrt(kd / ki), kp / ki)
    return np.where(ki > 0.0, tt, np.inf)


def pack_params(kp, ki, kd, *, u_min: float = DEFAULTS['u_min'],
                u_max: float = DEFAULTS['u_max'], d_filter_tau=DEFAULTS['d_filter_tau'],
                tracking_tau=DEFAULTS['tracking_tau'], i_min=None, i_max=None,
                ke=DEFAULTS['ke'], kde=DEFAULTS['kde'],
                setpoint_weight=DEFAULTS['setpoint_weight'],
                d_setpoint_weight=DEFAULTS['d_setpoint_weight'],
                i_deadband=DEFAULTS['i_deadband'], kp1_scale=DEFAULTS['kp1_scale'],
                ki1_scale=DEFAULTS['ki1_scale'], kd1_scale=DEFAULTS['kd1_scale'],
                batch: int | None = None) -> np.ndarray:
    """Pack gains and settings into the kernel parameter array.

    Every argument is a scalar or a (B,) array (broadcast together).

    Parameters
    ----------
    kp : float >= 0 [V s/rad]
    ki : float >= 0 [V/rad]
        0: no integral action (the integral term stays where it is).
    kd : float >= 0 [V s^2/rad]
    u_min, u_max : float, u_min < u_max [V]
        Output clamp (default the drive profile's AO range, 0..5 V on the USB-6008).
    d_filter_tau : float >= 0 [s]
        Derivative filter time constant Tf (cutoff 1 / (2 pi Tf) Hz).
    tracking_tau : float >= 0 [s]
        Back-calculation tracking time constant Tt; 0: derived from the gains
        (:func:`derived_tracking_tau`).
    i_min, i_max : float [V], optional
        Integral-term clamp (default ``[-(u_max - u_min), u_max - u_min]``: the integral may
        offset a proportional term as large as the output span, which bumpless transfer
        needs). ``-inf`` / ``inf``: no clamp on that side.
    ke : float > 0 [s/rad]
        Error normalizing gain of the fuzzy tuner.
    kde : float > 0 [s^2/rad]
        Error-rate normalizing gain.
    setpoint_weight : float in [0, 1]
        b: the proportional term acts on ``b r - y`` (1: the error; 0: the measurement).
    d_setpoint_weight : float in [0, 1]
        c: with ``derivative_on='measurement'`` the derivative acts on ``c r - y`` (0: the
        measurement; 1 is the error). Ignored with ``derivative_on='error'``.
    i_deadband : float >= 0 [rad/s]
        No integration while ``|e| <= i_deadband`` (0: none).
    kp1_scale, ki1_scale, kd1_scale : float in [0, 1]
        Output scaling of the fuzzy multipliers about 1 (module docstring; 1: the rules
        file's universes, 0: the plain PID).
    batch : int, optional
        Batch size (default: from the array arguments).

    Returns
    -------
    ndarray (B, NP) float64

    Raises
    ------
    ValueError
        Negative gains, non-finite values, u_min >= u_max, i_min > i_max (or a clamp that
        excludes every finite value), Tf < 0, Tt < 0, ke <= 0, kde <= 0, weights outside
        [0, 1], a negative dead-band.
    """
    span = np.asarray(u_max, dtype=np.float64) - np.asarray(u_min, dtype=np.float64)
    i_min = -span if i_min is None else i_min
    i_max = span if i_max is None else i_max
    named = {'kp': kp, 'ki': ki, 'kd': kd, 'u_min': u_min, 'u_max': u_max,
             'd_filter_tau': d_filter_tau, 'tracking_tau': tracking_tau, 'i_min': i_min,
             'i_max': i_max, 'ke': ke, 'kde': kde, 'setpoint_weight': setpoint_weight,
             'd_setpoint_weight': d_setpoint_weight, 'i_deadband': i_deadband,
             'kp1_scale': kp1_scale, 'ki1_scale': ki1_scale, 'kd1_scale': kd1_scale}
    if batch is None:
        batch = max([np.size(v) for v in named.values()])
    c = {k: _col(k, v, batch, allow_inf=k in ('i_min', 'i_max')) for k, v in named.items()}
    for k in ('kp', 'ki', 'kd', 'd_filter_tau', 'tracking_tau', 'i_deadband'):
        if np.any(c[k] < 0):
            raise ValueError(f'{k}: must be >= 0, got {c[k][c[k] < 0][0]}')
    for k in ('ke', 'kde'):
        if np.any(c[k] <= 0):
            raise ValueError(f'{k}: must be > 0, got {c[k][c[k] <= 0][0]}')
    for k in ('setpoint_weight', 'd_setpoint_weight'):
        if np.any((c[k] < 0.0) | (c[k] > 1.0)):
            raise ValueError(f'{k}: must be in [0, 1], got {c[k][(c[k] < 0) | (c[k] > 1)][0]}')
    for k in ('kp1_scale', 'ki1_scale', 'kd1_scale'):
        if np.any((c[k] < 0.0) | (c[k] > 1.0)):
            raise ValueError(f'{k}: must be in [0, 1], got '
                             f'{c[k][(c[k] < 0) | (c[k] > 1)][0]}')
    if np.any(c['u_min'] >= c['u_max']):
        raise ValueError('u_min must be < u_max')
    if np.any(c['i_min'] > c['i_max']):
        raise ValueError('i_min must be <= i_max')
    if np.any(c['i_min'] == np.inf) or np.any(c['i_max'] == -np.inf):
        raise ValueError('i_min must be < inf and i_max > -inf')
    tt = c['tracking_tau']
    if np.any(tt == 0.0):
        tt = np.where(tt == 0.0, derived_tracking_tau(c['kp'], c['ki'], c['kd']), tt)
    p = np.empty((batch, NP))
    p[:, P_KP], p[:, P_KI], p[:, P_KD] = c['kp'], c['ki'], c['kd']
    p[:, P_UMIN], p[:, P_UMAX] = c['u_min'], c['u_max']
    p[:, P_TF], p[:, P_TT] = c['d_filter_tau'], tt
    p[:, P_IMIN], p[:, P_IMAX] = c['i_min'], c['i_max']
    p[:, P_KE], p[:, P_KDE] = c['ke'], c['kde']
    p[:, P_B], p[:, P_C] = c['setpoint_weight'], c['d_setpoint_weight']
    p[:, P_IDB] = c['i_deadband']
    p[:, P_SKP], p[:, P_SKI], p[:, P_SKD] = c['kp1_scale'], c['ki1_scale'], c['kd1_scale']
    return p


def _code(table: dict, name: str, v) -> int:
    if isinstance(v, str):
        if v not in table:
            raise ValueError(f'{name}: unknown {v!r} (one of {", ".join(table)})')
        return table[v]
    if int(v) not in table.values():
        raise ValueError(f'{name}: unknown code {v!r}')
    return int(v)


def pack_options(mode='pid', derivative_on='measurement', anti_windup='back_calculation',
                 batch: int = 1) -> np.ndarray:
    """Pack the integer options (names or codes) for a batch.

    Parameters
    ----------
    mode : str
        ``'off'`` or a controller type of :mod:`pmsm_controller.controllers` (``'pid'``,
        ``'fstpid'``).
    derivative_on : {'measurement', 'error'}
    anti_windup : {'back_calculation', 'conditional_integration', 'none'}
    batch : int >= 1

    Returns
    -------
    ndarray (B, NO) int64
    """
    o = np.empty((batch, NO), dtype=np.int64)
    o[:, O_MODE] = _code(MODES, 'mode', mode)
    o[:, O_DERIV] = _code(DERIVS, 'derivative_on', derivative_on)
    o[:, O_AW] = _code(ANTI_WINDUPS, 'anti_windup', anti_windup)
    return o


def init_state(batch: int = 1, u0: float = 0.0) -> np.ndarray:
    """State at rest (what a reset gives): zero integral, no history, last output ``u0``.

    ``u0`` is what a held sample answers; the first active sample starts from rest (I = 0),
    not from ``u0``: for a bumpless start from a voltage use :func:`track_output`.

    Returns
    -------
    ndarray (B, NS) float64
    """
    s = np.zeros((batch, NS))
    s[:, S_U] = u0
    s[:, S_MODE] = -1.0
    s[:, S_KP] = np.nan
    s[:, S_KD] = np.nan
    s[:, S_B] = np.nan
    s[:, S_C] = np.nan
    return s


def _out(state, out) -> np.ndarray:
    if out is None:
        return np.array(state, dtype=np.float64, copy=True)
    if out.shape[-1] != NS:
        raise ValueError(f'out: need {NS} state columns, got shape {out.shape}')
    if out is not state:
        out[...] = state
    return out


def track_output(state: np.ndarray, u, out: np.ndarray | None = None) -> np.ndarray:
    """``state`` whose last output is ``u`` [V], applied by someone else: the next active
    sample starts from ``u`` (bumpless; with Ki > 0), also on a fresh state.

    The state is marked as tracking (mode off), so the next active sample re-initializes
    the integral term from ``u``. Returns a copy, or writes ``out`` (which may be ``state``).
    """
    s = _out(state, out)
    s[..., S_U] = u
    s[..., S_MODE] = MODE_OFF
    return s


def reset_state(state: np.ndarray, keep_integral: bool = False,
                out: np.ndarray | None = None) -> np.ndarray:
    """The rest state (:func:`init_state`), keeping the integral term if ``keep_integral``.

    With the integral kept, the next sample starts with no derivative history and no
    bumpless re-initialization: ``u = P + I_kept + 0`` (control_toolbox's
    ``reset(save_i_term=true)``). Returns a copy, or writes ``out`` (may be ``state``).
    """
    s = _out(state, out)
    keep = np.array(s[..., S_I], copy=True)
    s[...] = init_state(1)[0]
    if keep_integral:
        s[..., S_I] = keep
    return s


def make_scratch() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scratch arrays ``(h, xs, res)`` for :func:`step_one` and :func:`law_core`."""
    return _make_scratch()


@njit
def make_scratch_jit():
    """:func:`make_scratch`, callable from jitted code."""
    return np.empty((5, NSETS)), np.empty(SCRATCH_BREAKS), np.empty(3)


_make_scratch = make_scratch_jit


@njit(inline='always')
def _clip(x, lo, hi):
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(inline='always')
def uses_fuzzy(mode) -> bool:
    """Whether law code ``mode`` runs the fuzzy tuner (the fuzzy controller types)."""
    return mode == MODE_FSTPID


@njit(error_model='numpy', inline='always')
def law_coefficients(p, dt):
    """Per-period constants of the law: ``(a, g)`` for period ``dt`` [s] and params ``p``.

    ``a = dt / (Tf + dt)`` (derivative filter) and ``g = min(dt / Tt, 1)`` (back-calculation
    gain). A caller with a constant period (the tuner's loop) computes them once; the values
    are bit for bit those :func:`step_one` computes per sample.
    """
    a = dt / (p[P_TF] + dt)
    g = dt / p[P_TT]
    if g > 1.0:
        g = 1.0
    return a, g


@njit(error_model='numpy', inline='always')
def law_core(p, o, in_mf, out_mf, rules, r, y, dt, a, g, s, t, h, xs, res, part,
             fuzzy=True, terms=True) -> float:
    """The law itself, one sample of one batch element (inlined into every caller).

    Same as :func:`step_one`, with the per-period constants ``a, g`` from
    :func:`law_coefficients` (for this ``dt``) and ``part`` the partition mask of the output
    sets (:func:`pmsm_controller.fuzzy.partition_mask`, or -1: computed when needed) passed
    in, so a loop at a constant period computes them once. Writes every ``t`` column.

    Two compile-time switches (pass them as literals) let a caller drop code it cannot use;
    the arithmetic of ``u`` and ``s`` is the same either way:

    * ``fuzzy=False`` is allowed only when ``uses_fuzzy(o[O_MODE])`` is false on every call
      (the tuner's loop for a PID candidate): the fuzzy branch and its array arguments
      vanish.
    * ``terms=False``: ``t`` is not written (a caller that reads only ``u`` and ``s``).
    """
    u_last = s[S_U]
    if terms:
        t[T_U] = u_last
        t[T_SAT] = 0.0
        t[T_I] = s[S_I]
        nan = np.nan
        t[T_E] = nan
        t[T_P] = nan
        t[T_D] = nan
        t[T_KP] = nan
        t[T_KI] = nan
        t[T_KD] = nan
        t[T_KP1] = nan
        t[T_KI1] = nan
        t[T_KD1] = nan
        t[T_DE] = nan
    if not (np.isfinite(r) and np.isfinite(y) and np.isfinite(dt)) or dt < 0.0:
        if terms:
            t[T_STATUS] = ST_REJECT
        return u_last
    e = r - y
    if not np.isfinite(e):
        if terms:
            t[T_STATUS] = ST_REJECT
        return u_last
    if terms:
        t[T_E] = e
    if dt == 0.0:
        if terms:
            t[T_STATUS] = ST_HOLD
        return u_last
    mode = o[O_MODE]
    # The differentiated signal: c r - y (c = 0: -y exactly), or the error (c = 1).
    if o[O_DERIV] == DERIV_ERROR:
        c = 1.0
        sig = e
    else:
        c = p[P_C]
        sig = -y if c == 0.0 else c * r - y
    if mode == MODE_OFF:
        s[S_DPREV] = sig
        s[S_EPREV] = e
        s[S_INIT] = 1.0
        s[S_MODE] = MODE_OFF
        s[S_C] = c
        if terms:
            t[T_STATUS] = ST_OFF
        return u_last
    kp = p[P_KP]
    ki = p[P_KI]
    kd = p[P_KD]
    # Everything is computed into locals first; the state is written only when the result is
    # finite (a finite but absurd sample such as 1e308 rad/s can overflow to inf/nan).
    init = s[S_INIT] > 0.0
    if init:
        if c == s[S_C]:
            df = s[S_DF] + a * ((sig - s[S_DPREV]) / dt - s[S_DF])
        else:
            # c or the derivative form changed: no difference quotient across the change
            df = s[S_DF]
        ef = s[S_EF] + a * ((e - s[S_EPREV]) / dt - s[S_EF])
    else:
        df = 0.0
        ef = 0.0
    m1 = 1.0
    m2 = 1.0
    m3 = 1.0
    if fuzzy and uses_fuzzy(mode):
        en = _clip(p[P_KE] * e, -1.0, 1.0)
        dn = _clip(p[P_KDE] * ef, -1.0, 1.0)
        if np.isfinite(en) and np.isfinite(dn):
            pm = part if part >= 0 else partition_mask(out_mf)
            fuzzy_eval_mask(in_mf, out_mf, rules, en, dn, h, xs, res, pm)
            m1 = res[0]
            m2 = res[1]
            m3 = res[2]
            # output scaling about 1 (s = 1: the multiplier as computed, bit for bit)
            if p[P_SKP] != 1.0:
                m1 = 1.0 + p[P_SKP] * (m1 - 1.0)
            if p[P_SKI] != 1.0:
                m2 = 1.0 + p[P_SKI] * (m2 - 1.0)
            if p[P_SKD] != 1.0:
                m3 = 1.0 + p[P_SKD] * (m3 - 1.0)
    kp2 = kp * m1
    ki2 = ki * m2
    kd2 = kd * m3
    b = p[P_B]
    P = kp2 * (e if b == 1.0 else b * r - y)
    D = kd2 * df
    imin = p[P_IMIN]
    imax = p[P_IMAX]
    if b != 1.0:
        # the clamp about the share of the reference the P term leaves to I (module doc)
        off = kp * (1.0 - b) * r
        imin += off
        imax += off
    I = s[S_I]
    # Bumpless transfer on a mode change or a change of the base Kp, Kd or of b, when there
    # is integral action to carry it (with Ki = 0 nothing would ever remove the offset).
    was = s[S_MODE]
    if ki != 0.0 and was >= 0.0 and (was != mode or (was > 0.0 and (
            kp != s[S_KP] or kd != s[S_KD] or b != s[S_B]))):
        I = _clip(u_last - P - D, imin, imax)
    v = P + I + D
    umin = p[P_UMIN]
    umax = p[P_UMAX]
    u = _clip(v, umin, umax)
    sat = 0.0
    if v > umax:
        sat = 1.0
    elif v < umin:
        sat = -1.0
    db = p[P_IDB]
    if db > 0.0 and abs(e) <= db:
        inc = 0.0
    else:
        inc = ki2 * e * dt
    aw = o[O_AW]
    if ki == 0.0:
        inew = I
    elif aw == AW_BACK_CALC:
        inew = I + inc + g * (u - v)
    elif aw == AW_CONDITIONAL:
        inew = I if sat * inc > 0.0 else I + inc
    else:
        inew = I + inc
    inew = _clip(inew, imin, imax)
    if not (np.isfinite(v) and np.isfinite(inew) and np.isfinite(df) and np.isfinite(ef)):
        if terms:
            t[T_STATUS] = ST_REJECT
        return u_last
    s[S_DF] = df
    s[S_EF] = ef
    s[S_I] = inew
    s[S_DPREV] = sig
    s[S_EPREV] = e
    s[S_U] = u
    s[S_INIT] = 1.0
    s[S_MODE] = mode
    s[S_KP] = kp
    s[S_KD] = kd
    s[S_B] = b
    s[S_C] = c
    if not terms:
        return u
    t[T_U] = u
    t[T_P] = P
    t[T_I] = I
    t[T_D] = D
    t[T_KP] = kp2
    t[T_KI] = ki2
    t[T_KD] = kd2
    t[T_SAT] = sat
    t[T_STATUS] = ST_OK
    t[T_KP1] = m1
    t[T_KI1] = m2
    t[T_KD1] = m3
    t[T_DE] = ef
    return u


@njit(error_model='numpy')
def step_one(p, o, in_mf, out_mf, rules, r, y, dt, s, t, h, xs, res) -> float:
    """One sample of the law for one batch element, in place on ``s`` (NS,) and ``t`` (NT,).

    ``p`` (NP,), ``o`` (NO,) are that element's params and options; ``h``, ``xs``, ``res`` are
    scratch from :func:`make_scratch`. Returns ``u`` [V]. (:func:`law_core` with the
    per-period constants computed here.)
    """
    a, g = law_coefficients(p, dt)
    return law_core(p, o, in_mf, out_mf, rules, r, y, dt, a, g, s, t, h, xs, res, -1)


@njit(error_model='numpy')
def step_kernel(params, opts, in_mf, out_mf, rules, r, y, dt, state, terms) -> None:
    """One sample for the whole batch, in place on ``state`` (B, NS) and ``terms`` (B, NT).

    ``r``, ``y``, ``dt`` are (B,) float64 [rad/s, rad/s, s].
    """
    h, xs, res = _make_scratch()
    part = partition_mask(out_mf)
    for b in range(params.shape[0]):
        p = params[b]
        a, g = law_coefficients(p, dt[b])
        law_core(p, opts[b], in_mf, out_mf, rules, r[b], y[b], dt[b], a, g, state[b],
                 terms[b], h, xs, res, part)


@njit(error_model='numpy')
def trace_kernel(params, opts, in_mf, out_mf, rules, r, y, dt, state, u, terms) -> None:
    """A whole trace: ``r``, ``y`` (B, N), ``dt`` (N,); writes ``u`` (B, N), ``terms``
    (B, N, NT); ``state`` (B, NS) is advanced in place."""
    h, xs, res = _make_scratch()
    part = partition_mask(out_mf)
    for b in range(params.shape[0]):
        p = params[b]
        o = opts[b]
        s = state[b]
        for k in range(r.shape[1]):
            a, g = law_coefficients(p, dt[k])
            u[b, k] = law_core(p, o, in_mf, out_mf, rules, r[b, k], y[b, k], dt[k], a, g, s,
                               terms[b, k], h, xs, res, part)


def kernel_array(x, dtype=np.float64) -> np.ndarray:
    """``x`` as the kernels take every array: C-contiguous, aligned and writable (a copy only
    when ``x`` is not), so a kernel has one compiled signature whatever the caller passes (a
    read-only broadcast view would be a second one, compiled again)."""
    return np.require(x, dtype, ['C', 'A', 'W'])


def _batch_in(x, batch: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    try:
        return kernel_array(np.broadcast_to(a, (batch,)))
    except ValueError:
        raise ValueError(f'{name}: shape {a.shape} does not match batch {batch}') from None


def _check(params, opts, state):
    params = kernel_array(params)
    opts = kernel_array(opts, np.int64)
    state = np.array(state, dtype=np.float64, copy=True, order='C')
    if params.ndim != 2 or params.shape[1] != NP:
        raise ValueError(f'params: need shape (B, {NP}), got {params.shape}')
    B = params.shape[0]
    if opts.shape != (B, NO):
        opts = kernel_array(np.broadcast_to(opts.reshape(-1, NO), (B, NO)), np.int64)
    if state.shape != (B, NS):
        raise ValueError(f'state: need shape ({B}, {NS}), got {state.shape}')
    return params, opts, state, B


def step(params, opts, tables, r, y, dt, state) -> LawResult:
    """One sample of the law with explicit state (inputs are not modified).

    Parameters
    ----------
    params : ndarray (B, NP)
        From :func:`pack_params`.
    opts : ndarray (B, NO) int64
        From :func:`pack_options`.
    tables : FuzzyTables
        Rule base (used by the fuzzy controller types).
    r, y : float or ndarray (B,) [rad/s]
        Reference and measured speed.
    dt : float or ndarray (B,) [s]
        Time since the previous sample.
    state : ndarray (B, NS)

    Returns
    -------
    LawResult
        ``u`` (B,) [V], ``state`` (B, NS) after the sample, ``terms`` (B, NT) (columns
        TERM_NAMES); unpacks as ``u, state, terms``.
    """
    params, opts, state, B = _check(params, opts, state)
    terms = np.empty((B, NT))
    step_kernel(params, opts, tables.in_mf, tables.out_mf, tables.rules,
                _batch_in(r, B, 'r'), _batch_in(y, B, 'y'), _batch_in(dt, B, 'dt'), state,
                terms)
    return LawResult(terms[:, T_U].copy(), state, terms)


def run_trace(params, opts, tables, r, y, dt, state) -> LawResult:
    """Run a recorded trace through the law (offline replay).

    Parameters
    ----------
    r, y : ndarray (B, N) or (N,) [rad/s]
    dt : float or ndarray (N,) [s]

    Returns
    -------
    LawResult
        ``u`` (B, N) [V], ``state`` (B, NS) after the last sample, ``terms`` (B, N, NT);
        unpacks as ``u, state, terms`` (the order of :func:`step`).
    """
    params, opts, state, B = _check(params, opts, state)
    r = np.asarray(r, dtype=np.float64)
    r = kernel_array(np.broadcast_to(r, (B, r.shape[-1])))
    y = kernel_array(np.broadcast_to(np.asarray(y, dtype=np.float64), r.shape))
    dt = kernel_array(np.broadcast_to(np.asarray(dt, dtype=np.float64), (r.shape[1],)))
    u = np.empty(r.shape)
    terms = np.empty((B, r.shape[1], NT))
    trace_kernel(params, opts, tables.in_mf, tables.out_mf, tables.rules, r, y, dt, state, u,
                 terms)
    return LawResult(u, state, terms)


def step_numpy(params, opts, tables, r, y, dt, state) -> LawResult:
    """The same law as :func:`step` in plain vectorized numpy (the benchmark baseline)."""
    params, opts, state, B = _check(params, opts, state)
    s = state
    r = _batch_in(r, B, 'r')
    y = _batch_in(y, B, 'y')
    dt = _batch_in(dt, B, 'dt')
    p = params
    t = np.full((B, NT), np.nan)
    u_last = s[:, S_U].copy()
    t[:, T_U] = u_last
    t[:, T_SAT] = 0.0
    t[:, T_I] = s[:, S_I]
    with np.errstate(over='ignore', invalid='ignore'):
        e = r - y
    ok = np.isfinite(r) & np.isfinite(y) & np.isfinite(dt) & (dt >= 0.0) & np.isfinite(e)
    t[:, T_STATUS] = np.where(ok, ST_HOLD, ST_REJECT)
    t[ok, T_E] = e[ok]
    mode = opts[:, O_MODE]
    err = opts[:, O_DERIV] == DERIV_ERROR
    c = np.where(err, 1.0, p[:, P_C])
    with np.errstate(over='ignore', invalid='ignore'):
        sig = np.where(err, e, np.where(c == 0.0, -y, c * r - y))
    live = ok & (dt > 0.0)
    off = live & (mode == MODE_OFF)
    if off.any():
        s[off, S_DPREV] = sig[off]
        s[off, S_EPREV] = e[off]
        s[off, S_INIT] = 1.0
        s[off, S_MODE] = MODE_OFF
        s[off, S_C] = c[off]
        t[off, T_STATUS] = ST_OFF
    act = live & (mode != MODE_OFF)
    if not act.any():
        return LawResult(t[:, T_U].copy(), s, t)
    ix = np.flatnonzero(act)
    with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
        return _active_numpy(p, opts, tables, s, t, ix, r, y, e, dt, sig, c, mode, u_last)


def _active_numpy(p, opts, tables, s, t, ix, r, y, e, dt, sig, c, mode, u_last):
    from pmsm_controller.fuzzy_numpy import fuzzy_multipliers_numpy

    pa, sa, ea, dta, sg, ca = p[ix], s[ix], e[ix], dt[ix], sig[ix], c[ix]
    ra, ya = r[ix], y[ix]
    a = dta / (pa[:, P_TF] + dta)
    init = sa[:, S_INIT] > 0.0
    dq = np.where(ca == sa[:, S_C], a * ((sg - sa[:, S_DPREV]) / dta - sa[:, S_DF]), 0.0)
    df = np.where(init, np.where(ca == sa[:, S_C], sa[:, S_DF] + dq, sa[:, S_DF]), 0.0)
    ef = np.where(init, sa[:, S_EF] + a * ((ea - sa[:, S_EPREV]) / dta - sa[:, S_EF]), 0.0)
    m = np.ones((ix.size, 3))
    en = np.clip(pa[:, P_KE] * ea, -1.0, 1.0)
    dn = np.clip(pa[:, P_KDE] * ef, -1.0, 1.0)
    fz = (mode[ix] == MODE_FSTPID) & np.isfinite(en) & np.isfinite(dn)
    if fz.any():
        m[fz] = fuzzy_multipliers_numpy(en[fz], dn[fz], tables)
        for j, col in enumerate((P_SKP, P_SKI, P_SKD)):
            sc = pa[:, col]
            m[:, j] = np.where(fz & (sc != 1.0), 1.0 + sc * (m[:, j] - 1.0), m[:, j])
    kp, ki, kd, b = pa[:, P_KP], pa[:, P_KI], pa[:, P_KD], pa[:, P_B]
    kp2, ki2, kd2 = kp * m[:, 0], ki * m[:, 1], kd * m[:, 2]
    P = kp2 * np.where(b == 1.0, ea, b * ra - ya)
    D = kd2 * df
    off = np.where(b == 1.0, 0.0, kp * (1.0 - b) * ra)
    imin, imax = pa[:, P_IMIN] + off, pa[:, P_IMAX] + off
    was = sa[:, S_MODE]
    changed = (kp != sa[:, S_KP]) | (kd != sa[:, S_KD]) | (b != sa[:, S_B])
    bump = (ki != 0.0) & (was >= 0.0) & ((was != mode[ix]) | ((was > 0.0) & changed))
    I = np.where(bump, np.clip(u_last[ix] - P - D, imin, imax), sa[:, S_I])
    v = P + I + D
    u = np.clip(v, pa[:, P_UMIN], pa[:, P_UMAX])
    sat = np.where(v > pa[:, P_UMAX], 1.0, np.where(v < pa[:, P_UMIN], -1.0, 0.0))
    db = pa[:, P_IDB]
    inc = np.where((db > 0.0) & (np.abs(ea) <= db), 0.0, ki2 * ea * dta)
    aw = opts[ix, O_AW]
    g = np.minimum(dta / pa[:, P_TT], 1.0)
    inew = np.where(aw == AW_BACK_CALC, I + inc + g * (u - v),
                    np.where((aw == AW_CONDITIONAL) & (sat * inc > 0.0), I, I + inc))
    inew = np.clip(np.where(ki == 0.0, I, inew), imin, imax)
    good = np.isfinite(v) & np.isfinite(inew) & np.isfinite(df) & np.isfinite(ef)
    t[ix[~good], T_STATUS] = ST_REJECT
    keep = sa.copy()
    sa[:, S_I] = inew
    sa[:, S_DF], sa[:, S_EF] = df, ef
    sa[:, S_DPREV], sa[:, S_EPREV] = sg, ea
    sa[:, S_U] = u
    sa[:, S_INIT] = 1.0
    sa[:, S_MODE] = mode[ix]
    sa[:, S_KP], sa[:, S_KD] = kp, kd
    sa[:, S_B], sa[:, S_C] = b, ca
    sa[~good] = keep[~good]
    s[ix] = sa
    cols = (T_U, T_P, T_I, T_D, T_KP, T_KI, T_KD, T_SAT, T_KP1, T_KI1, T_KD1, T_DE)
    vals = (u, P, I, D, kp2, ki2, kd2, sat, m[:, 0], m[:, 1], m[:, 2], ef)
    ig = ix[good]
    for col, val in zip(cols, vals, strict=True):
        t[ig, col] = val[good]
    t[ig, T_STATUS] = ST_OK
    return LawResult(t[:, T_U].copy(), s, t)
