"""Physical drive model: PMSM in dq coordinates, the drive's current and speed loops, friction,
load and the speed signal path, as a batched numba kernel beside the LTI plant (``plant.py``).

The LTI plant *is* the identified Table 1 model, so identification, tuning and the tests on it
can only agree with each other. This model is built from parts instead (parameters and their
sources: ``data/physical_drive.yaml``; motor and gear: paper Table 3 via
``pmsm_common.drive.DRIVE.motor``), so the method can be measured on a drive that is neither
second order nor linear. One loop period ``ts`` (the DAQ's, 1 kHz) is ``n = ts / dt`` inner
periods ``dt`` (16 kHz); in inner period ``j``::

    DAQ command  u = DAC(u_cmd)                  held over the loop period (ZOH); with an I/O
                                                 delay the command switches at the first
                                                 inner period starting at or after its
                                                 arrival (pmsm_daq_bridge.io_delay)
    every m-th inner period (speed loop, T_w = m dt):
        w*   <- a_sp w* + (1 - a_sp) k_sp u      analog setpoint: scaling, first-order filter
        e     = w* - w_n
        i_q*  = sat(Kp e + x_w + Ki T_w e, +-I_max)      PI, conditional integration
    current loop (every inner period), i_d* = 0, field-oriented with decoupling:
        v_d*  = PI_d(i_d* - i_d) - p w L i_q
        v_q*  = PI_q(i_q* - i_q) + p w (L i_d + psi)
        |v*| <= V_max (scaled as a vector; the integrators hold while saturated)
        the voltage computed now is applied in the next inner period (computation delay)
    motor (surface PMSM, Ld = Lq = La, amplitude-invariant dq), over dt with the applied v:
        L di_d/dt = v_d - R i_d + p w L i_q
        L di_q/dt = v_q - R i_q - p w L i_d - p w psi
        J dw/dt   = 1.5 p psi i_q - B w - T_c sgn(w) - T_L
    (classic RK4 for the smooth part; Coulomb friction T_c sticks at w = 0 while
    |torque - T_L| <= T_c and never reverses the motion within a step)
    drive speed filter   w_n <- a_n w_n + (1 - a_n) w
    analog speed output  v_ao <- a_ao v_ao + (1 - a_ao) w_n / speed_per_volt
    DAQ speed            omega = clip(ADC(v_ao + noise) * speed_per_volt)  at the period start

with ``J = Jm + Jg + J_load``, ``B = Bm + Bg / N^2`` (Table 3 referred to the motor shaft) and
the load torque ``T_L`` [N m] at the motor shaft (positive brakes forward motion, as in the LTI
plant). State per plant (``nx = 13``): ``i_d, i_q, w, v_d, v_q`` (applied voltages), ``x_d,
x_q`` (current PI integrals), ``i_q*``, ``w*``, ``x_w``, ``w_n``, ``v_ao``, inner phase.

:class:`PhysicalPlant` has the interface of :class:`pmsm_daq_bridge.plant.Plant` (batched
``step``/``simulate`` with state in and out, and the float path the node runs), so
``sim_plant`` runs either. :func:`small_signal_ss` is the model's own analytic linearization
(inner delays as first-order lags; as zeros-poles-gain :func:`small_signal_zpk`, as a
transfer function :func:`small_signal_tf`) and :func:`fit_speed_loop` fits the speed loop to
a target model (Table 1) on it.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np
import yaml
from pmsm_common.drive import DRIVE, DriveProfile
from pmsm_common.jit import njit
from pmsm_identification.lti import StateSpace, Zpk, balance, feedback, series

from pmsm_daq_bridge.daq_profile import (
    CONVERTERS,
    IDEAL,
    DaqProfile,
    adc,
    adc_scalar,
    dac,
    dac_scalar,
)
from pmsm_daq_bridge.io_delay import IoTiming, schedule, switch_index
from pmsm_daq_bridge.plant import PlantRun, measured_run

__all__ = ['PhysicalDrive', 'PhysicalPlant', 'load_physical_drive', 'small_signal_ss',
           'small_signal_zpk', 'small_signal_tf',
           'fit_speed_loop', 'simulate_motor', 'DEFAULT_PATH', 'STATE_NAMES', 'NX']

DEFAULT_PATH = 'physical_drive.yaml'
STATE_NAMES = ('i_d', 'i_q', 'omega', 'v_d', 'v_q', 'x_d', 'x_q', 'i_q_ref', 'omega_ref',
               'x_w', 'omega_n', 'v_ao', 'phase')
NX = len(STATE_NAMES)
ID, IQ, W, VD, VQ, XD, XQ, IQR, WSP, XW, WN, VAO, PH = range(NX)

# packed parameter vector of the kernels
(P_DT, P_NIN, P_DEC, P_R, P_L, P_PSI, P_P, P_KT, P_J, P_B, P_TC, P_VMAX, P_IMAX, P_KPC, P_KIC,
 P_KSP, P_ASP, P_KPW, P_KIW, P_AN, P_AAO, P_AOS, P_TW) = range(23)
NP = 23


class PhysicalDriveError(ValueError):
    """A physical drive file that cannot be read or is not valid (one line)."""


@dataclass(frozen=True)
class PhysicalDrive:
    """Parameters of the physical drive model, SI units (see ``data/physical_drive.yaml``).

    Motor and gear (Table 3) and ``speed_per_volt`` come from a
    :class:`pmsm_common.drive.DriveProfile`; ``current_kp``, ``current_ki`` and
    ``setpoint_scale`` are derived when None (see :meth:`resolved`).
    """

    kt: float                   # N m / A rms (Table 3)
    ra: float                   # ohm
    la: float                   # H
    jm: float                   # kg m^2
    bm: float                   # N m s/rad
    jg: float                   # kg m^2
    bg: float                   # N m s/rad at the gear output
    n: float                    # gear ratio
    speed_per_volt: float       # rad/s per V of the analog speed output
    pole_pairs: int = 3
    kt_rms_basis: bool = True
    j_load: float = 1.0e-3
    coulomb: float = 0.05
    inner_rate_hz: float = 16000.0
    dc_link: float = 560.0
    voltage_limit_fraction: float = 1.0 / math.sqrt(3.0)
    current_limit: float = 20.0
    current_kp: float | None = None
    current_ki: float | None = None
    decimation: int = 4
    setpoint_scale: float | None = None
    # speed loop: defaults are the reduced-model design for Table 1 (the packaged file holds
    # the values fitted on the whole model)
    setpoint_tau: float = 2.26e-3
    kp: float = 0.127
    ki: float = 56.1
    speed_filter_tau: float = 5e-4
    ao_filter_tau: float = 1e-3
    target_gain: float = DRIVE.model.static_gain   # of the setpoint path [speed-V per V]

    def __post_init__(self) -> None:
        for name, v in asdict(self).items():
            if v is None or isinstance(v, bool):
                continue
            if not math.isfinite(float(v)):
                raise PhysicalDriveError(f'{name}: must be finite, got {v!r}')
        positive = ('kt', 'ra', 'la', 'jm', 'jg', 'n', 'speed_per_volt', 'inner_rate_hz',
                    'dc_link', 'voltage_limit_fraction', 'current_limit', 'ki')
        for name in positive:
            if not getattr(self, name) > 0:
                raise PhysicalDriveError(f'{name}: must be > 0, got {getattr(self, name)!r}')
        for name in ('bm', 'bg', 'j_load', 'coulomb', 'kp', 'setpoint_tau',
                     'speed_filter_tau', 'ao_filter_tau'):
            if not getattr(self, name) >= 0:
                raise PhysicalDriveError(f'{name}: must be >= 0, got {getattr(self, name)!r}')
        for name in ('current_kp', 'current_ki', 'setpoint_scale'):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise PhysicalDriveError(f'{name}: must be > 0 or null, got {v!r}')
        if int(self.pole_pairs) != self.pole_pairs or self.pole_pairs < 1:
            raise PhysicalDriveError(f'pole_pairs: need an integer >= 1, got {self.pole_pairs!r}')
        if int(self.decimation) != self.decimation or self.decimation < 1:
            raise PhysicalDriveError(f'decimation: need an integer >= 1, got {self.decimation!r}')

    # -- derived values --------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Inner (current-loop) period [s]."""
        return 1.0 / self.inner_rate_hz

    @property
    def t_speed(self) -> float:
        """Speed-loop period ``decimation * dt`` [s]."""
        return self.decimation * self.dt

    @property
    def inertia(self) -> float:
        """``J = Jm + Jg + J_load`` at the motor shaft [kg m^2]."""
        return self.jm + self.jg + self.j_load

    @property
    def damping(self) -> float:
        """``B = Bm + Bg / N^2`` at the motor shaft [N m s/rad]."""
        return self.bm + self.bg / self.n**2

    @property
    def kt_dq(self) -> float:
        """Torque per ampere of dq (amplitude-invariant) q current ``1.5 p psi`` [N m/A]."""
        return self.kt / math.sqrt(2.0) if self.kt_rms_basis else self.kt

    @property
    def psi(self) -> float:
        """Permanent-magnet flux linkage ``psi`` [V s] (amplitude-invariant)."""
        return self.kt_dq / (1.5 * self.pole_pairs)

    @property
    def v_max(self) -> float:
        """Largest |v_dq| [V]."""
        return self.dc_link * self.voltage_limit_fraction

    @property
    def loop_delay(self) -> float:
        """Current-loop delay: one inner period of computation and half of PWM [s]."""
        return 1.5 * self.dt

    @property
    def kpc(self) -> float:
        """Current PI proportional gain [V/A] (modulus optimum when not given)."""
        return self.current_kp if self.current_kp is not None else \
            self.la / (2.0 * self.loop_delay)

    @property
    def kic(self) -> float:
        """Current PI integral gain [V/(A s)] (zero on the winding pole when not given)."""
        return self.current_ki if self.current_ki is not None else self.kpc * self.ra / self.la

    @property
    def k_sp(self) -> float:
        """Analog setpoint scaling [rad/s per V]."""
        return self.setpoint_scale if self.setpoint_scale is not None else \
            self.target_gain * self.speed_per_volt

    def with_(self, **changes) -> PhysicalDrive:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    def packed(self, ts: float) -> np.ndarray:
        """The kernels' parameter vector for loop period ``ts`` [s].

        Raises
        ------
        ValueError
            ``ts`` is not a whole number of inner periods.
        """
        n_in = ts * self.inner_rate_hz
        if not (n_in >= 1 and abs(n_in - round(n_in)) < 1e-6):
            raise ValueError(f'loop period {ts:g} s is not a whole number of inner periods '
                             f'(inner rate {self.inner_rate_hz:g} Hz)')
        dt = self.dt
        p = np.empty(NP)
        p[P_DT], p[P_NIN], p[P_DEC] = dt, round(n_in), self.decimation
        p[P_R], p[P_L], p[P_PSI], p[P_P] = self.ra, self.la, self.psi, self.pole_pairs
        p[P_KT], p[P_J], p[P_B], p[P_TC] = self.kt_dq, self.inertia, self.damping, self.coulomb
        p[P_VMAX], p[P_IMAX], p[P_KPC], p[P_KIC] = self.v_max, self.current_limit, self.kpc, \
            self.kic
        tw = self.t_speed
        p[P_KSP] = self.k_sp
        p[P_ASP] = math.exp(-tw / self.setpoint_tau) if self.setpoint_tau > 0 else 0.0
        p[P_KPW], p[P_KIW] = self.kp, self.ki
        p[P_AN] = math.exp(-dt / self.speed_filter_tau) if self.speed_filter_tau > 0 else 0.0
        p[P_AAO] = math.exp(-dt / self.ao_filter_tau) if self.ao_filter_tau > 0 else 0.0
        p[P_AOS] = 1.0 / self.speed_per_volt
        p[P_TW] = tw
        return p


_SECTIONS = {
    'motor': ('pole_pairs', 'kt_rms_basis'),
    'mechanics': ('j_load', 'coulomb'),
    'inverter': ('inner_rate_hz', 'dc_link', 'voltage_limit_fraction', 'current_limit',
                 'current_kp', 'current_ki'),
    'speed_loop': ('decimation', 'setpoint_scale', 'setpoint_tau', 'kp', 'ki',
                   'speed_filter_tau'),
    'speed_output': ('filter_tau',),
}
_FIELD = {('speed_output', 'filter_tau'): 'ao_filter_tau'}


def load_physical_drive(path: str | Path | None = None,
                        profile: DriveProfile = DRIVE) -> PhysicalDrive:
    """Read a physical drive file (default: the packaged ``data/physical_drive.yaml``).

    Each entry is ``{value, unit, source}``; motor and gear come from ``profile.motor``, the
    speed scaling from ``profile.speed_per_volt``, the setpoint path's static gain from
    ``profile.model``.

    Raises
    ------
    PhysicalDriveError
        Unreadable file, unknown or missing key, invalid value (one line, names the file).
    """
    if path is None or str(path) == '':
        ref = resources.files('pmsm_daq_bridge') / 'data' / DEFAULT_PATH
        text, where = ref.read_text(encoding='utf-8'), DEFAULT_PATH
    else:
        where = str(path)
        try:
            text = Path(path).read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError) as exc:
            raise PhysicalDriveError(f'{where}: cannot read: {exc}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise PhysicalDriveError(f'{where}: not YAML: {str(exc).splitlines()[0]}') from None
    if not isinstance(data, dict):
        raise PhysicalDriveError(f'{where}: a physical drive file is a mapping')
    kw = {}
    try:
        extra = sorted(set(data) - set(_SECTIONS) - {'schema'})
        if extra:
            raise PhysicalDriveError(f'unknown section {extra[0]!r}')
        for sec, keys in _SECTIONS.items():
            body = data.get(sec)
            if not isinstance(body, dict):
                raise PhysicalDriveError(f'missing section {sec!r}')
            extra = sorted(set(body) - set(keys))
            if extra:
                raise PhysicalDriveError(f'{sec}: unknown key {extra[0]!r}')
            for key in keys:
                entry = body.get(key)
                if not isinstance(entry, dict) or 'value' not in entry:
                    raise PhysicalDriveError(f'{sec}.{key}: need {{value, unit, source}}')
                kw[_FIELD.get((sec, key), key)] = entry['value']
        m = profile.motor
        g0 = profile.model.static_gain
        return PhysicalDrive(kt=m.kt, ra=m.ra, la=m.la, jm=m.jm, bm=m.bm, jg=m.jg, bg=m.bg,
                             n=m.n, speed_per_volt=profile.speed_per_volt, target_gain=g0,
                             **kw)
    except (PhysicalDriveError, TypeError, ValueError) as exc:
        raise PhysicalDriveError(f'{where}: {exc}') from None


# ------------------------------------------------------------------------------- kernels
@njit(inline='always')
def _deriv(i_d, i_q, w, vd, vq, tl, fr, stuck, p):
    r, la, psi, pp, kt, j, b = p[P_R], p[P_L], p[P_PSI], p[P_P], p[P_KT], p[P_J], p[P_B]
    we = pp * w
    did = (vd - r * i_d + we * la * i_q) / la
    diq = (vq - r * i_q - we * la * i_d - we * psi) / la
    dw = 0.0 if stuck else (kt * i_q - b * w - fr - tl) / j
    return did, diq, dw


@njit
def _motor_step(i_d, i_q, w, vd, vq, tl, p):
    """One inner period of the motor and mechanics under constant ``vd, vq, tl``."""
    h = p[P_DT]
    tc = p[P_TC]
    stuck = False
    fr = 0.0
    if w > 0.0:
        fr = tc
    elif w < 0.0:
        fr = -tc
    else:
        drive = p[P_KT] * i_q - tl
        if abs(drive) <= tc:
            stuck = True
        else:
            fr = tc if drive > 0.0 else -tc
    k1 = _deriv(i_d, i_q, w, vd, vq, tl, fr, stuck, p)
    k2 = _deriv(i_d + 0.5 * h * k1[0], i_q + 0.5 * h * k1[1], w + 0.5 * h * k1[2],
                vd, vq, tl, fr, stuck, p)
    k3 = _deriv(i_d + 0.5 * h * k2[0], i_q + 0.5 * h * k2[1], w + 0.5 * h * k2[2],
                vd, vq, tl, fr, stuck, p)
    k4 = _deriv(i_d + h * k3[0], i_q + h * k3[1], w + h * k3[2], vd, vq, tl, fr, stuck, p)
    i_d1 = i_d + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    i_q1 = i_q + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    w1 = w + h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    # dry friction stops the shaft, it never reverses it
    if fr != 0.0 and (w1 > 0.0) != (fr > 0.0):
        w1 = 0.0
    return i_d1, i_q1, w1


@njit
def _inner(x, u, tl, p):
    """One inner period of the drive for one plant: state ``x`` (nx,) updated in place."""
    if x[PH] == 0.0:
        # speed loop: analog setpoint, filter, PI with current limit
        e = x[WSP] - x[WN]
        a = p[P_ASP]
        x[WSP] = a * x[WSP] + (1.0 - a) * p[P_KSP] * u
        xw = x[XW] + p[P_KIW] * p[P_TW] * e
        iq = p[P_KPW] * e + xw
        imax = p[P_IMAX]
        if iq > imax:
            iq = imax
            if e < 0.0:
                x[XW] = xw
        elif iq < -imax:
            iq = -imax
            if e > 0.0:
                x[XW] = xw
        else:
            x[XW] = xw
        x[IQR] = iq
    i_d, i_q, w = x[ID], x[IQ], x[W]
    # current loop: PI on d and q with decoupling, voltage limit, one period of delay
    we = p[P_P] * w
    la = p[P_L]
    kpc, kic, dt = p[P_KPC], p[P_KIC], p[P_DT]
    ed = -i_d
    eq = x[IQR] - i_q
    xd = x[XD] + kic * dt * ed
    xq = x[XQ] + kic * dt * eq
    vd = kpc * ed + xd - we * la * i_q
    vq = kpc * eq + xq + we * (la * i_d + p[P_PSI])
    mag = math.sqrt(vd * vd + vq * vq)
    vmax = p[P_VMAX]
    if mag > vmax:
        s = vmax / mag
        vd *= s
        vq *= s
    else:
        x[XD] = xd
        x[XQ] = xq
    vd_now, vq_now = x[VD], x[VQ]
    x[VD], x[VQ] = vd, vq
    i_d, i_q, w = _motor_step(i_d, i_q, w, vd_now, vq_now, tl, p)
    x[ID], x[IQ], x[W] = i_d, i_q, w
    an = p[P_AN]
    x[WN] = an * x[WN] + (1.0 - an) * w
    aa = p[P_AAO]
    x[VAO] = aa * x[VAO] + (1.0 - aa) * p[P_AOS] * x[WN]
    ph = x[PH] + 1.0
    x[PH] = 0.0 if ph >= p[P_DEC] else ph


@njit
def advance_kernel(x, u, tl, p):
    """One loop period of ``B`` plants: ``x`` (B, nx) in place, ``u``, ``tl`` (B,)."""
    nin = int(p[P_NIN])
    for b in range(x.shape[0]):
        xb = x[b]
        for _ in range(nin):
            _inner(xb, u[b], tl[b], p)


@njit
def advance_one_kernel(x, u, tl, p):
    """One loop period of one plant: ``x`` (nx,) in place under DAC output ``u`` and load
    ``tl`` (the node's float path: one call a period, nothing allocated)."""
    for _ in range(int(p[P_NIN])):
        _inner(x, u, tl, p)


@njit
def advance_switch_one_kernel(x, u0, sw_j, sw_v, cnt, tl, p):
    """:func:`advance_one_kernel` whose input switches within the period: ``u0`` at its
    start, then ``sw_v[s]`` from inner period ``sw_j[s]`` on (``cnt`` switches, in order)."""
    u = u0
    s = 0
    for j in range(int(p[P_NIN])):
        while s < cnt and sw_j[s] <= j:
            u = sw_v[s]
            s += 1
        _inner(x, u, tl, p)


@njit
def simulate_kernel(x, u, tl, p, y):
    """``N`` loop periods of ``B`` plants: ``y[b, k]`` = analog speed output at the start of
    period ``k`` [V]; ``x`` (B, nx) advanced in place."""
    nin = int(p[P_NIN])
    for b in range(x.shape[0]):
        xb = x[b]
        for k in range(u.shape[1]):
            y[b, k] = xb[VAO]
            for _ in range(nin):
                _inner(xb, u[b, k], tl[b, k], p)


@njit
def simulate_switch_kernel(x, u0, sw_j, sw_v, cnt, tl, p, y):
    """:func:`simulate_kernel` through the delay line: per period ``k`` the input ``u0[b, k]``,
    then ``sw_v[b, k, s]`` from inner period ``sw_j[b, k, s]`` on (``cnt[b, k]`` switches)."""
    nin = int(p[P_NIN])
    for b in range(x.shape[0]):
        xb = x[b]
        for k in range(u0.shape[1]):
            y[b, k] = xb[VAO]
            u = u0[b, k]
            s = 0
            c = cnt[b, k]
            for j in range(nin):
                while s < c and sw_j[b, k, s] <= j:
                    u = sw_v[b, k, s]
                    s += 1
                _inner(xb, u, tl[b, k], p)


@njit
def motor_kernel(x, v, tl, p, out):
    """The motor alone (no drive): ``x = (i_d, i_q, w)`` under dq voltages ``v`` (N, 2) and
    load ``tl`` (N,), one inner period each; ``out`` (N, 3) the state after each period."""
    i_d, i_q, w = x[0], x[1], x[2]
    for k in range(v.shape[0]):
        i_d, i_q, w = _motor_step(i_d, i_q, w, v[k, 0], v[k, 1], tl[k], p)
        out[k, 0], out[k, 1], out[k, 2] = i_d, i_q, w


def simulate_motor(drive: PhysicalDrive, v_dq, load=0.0, x0=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Open-loop motor (no drive loops): dq voltages ``v_dq`` (N, 2) [V] held one inner period
    each, load ``load`` [N m] (scalar or (N,)); returns ``(N, 3)``: ``i_d, i_q`` [A], ``w``
    [rad/s] after each inner period."""
    v = np.ascontiguousarray(v_dq, dtype=float)
    tl = np.ascontiguousarray(np.broadcast_to(np.asarray(load, dtype=float), (v.shape[0],)))
    out = np.empty((v.shape[0], 3))
    motor_kernel(np.asarray(x0, dtype=float), v, tl, drive.packed(drive.dt), out)
    return out


# ------------------------------------------------------------------ analytic small signal
def _lag(tau: float) -> StateSpace:
    """``1 / (tau s + 1)`` (a unit gain for ``tau = 0``)."""
    if tau <= 0.0:
        return StateSpace(np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0)
    return StateSpace([[-1.0 / tau]], [1.0 / tau], [1.0], 0.0)


def _pi(kp: float, ki: float) -> StateSpace:
    """``kp + ki / s``."""
    return StateSpace([[0.0]], [1.0], [ki], kp)


def small_signal_ss(drive: PhysicalDrive) -> StateSpace:
    """The model's continuous small-signal model, command V to analog speed output V, as a
    state space (:class:`pmsm_identification.lti.StateSpace`, balanced).

    Off the limits (no current or voltage saturation) and away from standstill (friction a
    constant), with the decoupling and EMF feed-forward exact, the drive is linear::

        w*  = k_sp / (tau_sp s + 1) u                   setpoint filter
        e   = w* - w_n
        i_q = Gc(s) (Kp + Ki / s) / (T_w/2 s + 1) e     hold lag, speed PI, current loop
        w   = kt / (J s + B) i_q                        mechanics
        w_n = w / (tau_n s + 1)                         speed filter (feedback and output)
        y   = w_n / speed_per_volt / (tau_ao s + 1)     analog output filter

    The closed current loop ``Gc`` is its PI ``kpc + kic / s`` on ``1/(L s + R)`` with the
    delay ``T_s = 1.5 dt`` as a lag ``1/(T_s s + 1)``, under unity feedback; the speed loop's
    sample-and-hold is a lag of ``T_w / 2``. The blocks are connected in state space
    (:func:`pmsm_identification.lti.series`, :func:`~pmsm_identification.lti.feedback`), the
    speed filter once (its output is both the feedback and the output path), so the model
    is minimal: order 9 with all lags present. No polynomial is formed.
    """
    winding = StateSpace([[-drive.ra / drive.la]], [1.0 / drive.la], [1.0], 0.0)
    current = feedback(series(_pi(drive.kpc, drive.kic), _lag(drive.loop_delay), winding))
    mech = StateSpace([[-drive.damping / drive.inertia]], [drive.kt_dq / drive.inertia],
                      [1.0], 0.0)
    forward = series(_lag(drive.t_speed / 2.0), _pi(drive.kp, drive.ki), current, mech,
                     _lag(drive.speed_filter_tau))              # e -> w_n
    setpoint = _lag(drive.setpoint_tau).scaled(drive.k_sp)
    output = _lag(drive.ao_filter_tau).scaled(1.0 / drive.speed_per_volt)
    return balance(series(setpoint, feedback(forward), output))


def small_signal_zpk(drive: PhysicalDrive) -> Zpk:
    """:func:`small_signal_ss` as zeros, poles and gain (command V to speed output V)."""
    return small_signal_ss(drive).zpk()


def small_signal_tf(drive: PhysicalDrive) -> tuple[np.ndarray, np.ndarray]:
    """:func:`small_signal_ss` as a transfer function, command V to analog speed output V:
    ``(num, den)`` (highest power first, monic ``den``, ``num`` padded to its length), from
    the zeros and poles of :func:`small_signal_zpk`.

    Coefficients reach 1e28: compute with the state space or the zeros and poles, not with
    these polynomials (``pmsm_identification.lti`` realizes a transfer function of this order
    from its roots).
    """
    return small_signal_zpk(drive).to_tf()


def fit_speed_loop(drive: PhysicalDrive, num=None, den=None, horizon: float = 0.25,
                   n: int = 2501) -> tuple[PhysicalDrive, dict]:
    """Fit the speed loop (``kp``, ``ki``, ``setpoint_tau``) so that :func:`small_signal_ss`'s
    step response matches ``num/den`` (speed-V per V; default the profile's Table 1 model).

    Starts from the reduced model (current loop, filters and delays ignored), where the fit
    is exact: ``Kp = (b J - B) / kt'``, ``Ki = c J / kt'``, ``tau_sp = Kp / Ki`` for
    ``s^2 + b s + c``. Returns the fitted drive and ``{'fit_percent', 'start', 'reduced'}``.

    Raises
    ------
    ValueError
        The target is not second order, or its damping needs a negative proportional gain
        (``b J < B``: the load inertia is too small for Table 1).
    """
    import scipy.optimize
    import scipy.signal

    if num is None or den is None:
        num, den = DRIVE.model.num, DRIVE.model.den
    num = np.asarray(num, dtype=float) / float(den[0])
    den = np.asarray(den, dtype=float) / float(den[0])
    if den.size != 3:
        raise ValueError('fit_speed_loop needs a second-order target s^2 + b s + c')
    b, c = den[1], den[2]
    J, B, kt = drive.inertia, drive.damping, drive.kt_dq
    kp0 = (b * J - B) / kt
    if not kp0 > 0:
        raise ValueError(f'target damping b = {b:g} 1/s needs J >= B/b = {B / b:.3g} kg m^2 '
                         f'(have {J:.3g}): raise j_load')
    ki0 = c * J / kt
    start = {'kp': kp0, 'ki': ki0, 'setpoint_tau': kp0 / ki0}
    t = np.linspace(0.0, horizon, n)
    _, y_ref = scipy.signal.step((num, den), T=t)
    scale = np.linalg.norm(y_ref - y_ref.mean())

    def resp(z):
        d = drive.with_(kp=float(z[0]), ki=float(z[1]), setpoint_tau=float(z[2]))
        ss = small_signal_ss(d)
        return scipy.signal.step((ss.a, ss.b[:, None], ss.c[None, :], [[ss.d]]), T=t)[1]

    z0 = np.array([kp0, ki0, kp0 / ki0])
    sol = scipy.optimize.least_squares(lambda z: (resp(z * z0) - y_ref) / scale,
                                       np.ones(3), bounds=(0.05, 20.0), x_scale=1.0)
    z = sol.x * z0
    fitted = drive.with_(kp=float(z[0]), ki=float(z[1]), setpoint_tau=float(z[2]))
    fit = 100.0 * (1.0 - np.linalg.norm(resp(z) - y_ref) / scale)
    fit_start = 100.0 * (1.0 - np.linalg.norm(resp(z0) - y_ref) / scale)
    return fitted, {'fit_percent': fit, 'fit_percent_reduced_design': fit_start,
                    'reduced': start}


# ---------------------------------------------------------------------------- the plant
class PhysicalPlant:
    """Batched physical drive with the interface of :class:`pmsm_daq_bridge.plant.Plant`.

    Parameters
    ----------
    drive : PhysicalDrive, optional
        Default: the packaged ``physical_drive.yaml`` on the default profile.
    ts : float > 0 [s]
        Loop period: a whole number of inner periods.
    speed_per_volt : float > 0 [rad/s per V]
        The DAQ side's scaling of the speed signal (the drive's analog output uses
        ``drive.speed_per_volt``; both are the profile's).
    noise_std : float >= 0 [V]
        Measurement noise on the speed signal before the ADC.
    profile : DaqProfile or None
        Converters (None: ideal, no clamp).
    max_speed : float > 0 [rad/s], optional
        Clamp of the reported speed (default the ADC range).
    io_delay, io_jitter : float >= 0 [s]
        I/O delay of the commands and its spread (:mod:`pmsm_daq_bridge.io_delay`): the drive
        sees a command from the first inner period that starts at or after its arrival.
        Default 0: the plain zero-order hold, bit for bit.

    The plant holds no state; noise is drawn from a caller-owned generator, one ``(B,)`` draw
    per sample, as in :class:`~pmsm_daq_bridge.plant.Plant`. ``load_gain`` is kept for the
    node's interface but unused: the load torque acts on the shaft.
    """

    kind = 'physical'

    def __init__(self, drive: PhysicalDrive | None = None, ts: float = DRIVE.ts, *,
                 speed_per_volt: float = DRIVE.speed_per_volt, noise_std: float = 0.0,
                 profile: DaqProfile | None = CONVERTERS, max_speed: float | None = None,
                 io_delay: float = 0.0, io_jitter: float = 0.0) -> None:
        if not (math.isfinite(speed_per_volt) and speed_per_volt > 0):
            raise ValueError(f'speed_per_volt must be > 0, got {speed_per_volt!r}')
        if not (math.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f'noise_std must be >= 0, got {noise_std!r}')
        self.drive = load_physical_drive() if drive is None else drive
        self._ts = float(ts)
        self.params = self.drive.packed(self._ts)
        self.speed_per_volt = float(speed_per_volt)
        self.noise_std = float(noise_std)
        self.load_gain = 0.0
        self.profile = IDEAL if profile is None else profile
        if max_speed is None:
            max_speed = (self.profile.ai_max * self.speed_per_volt if profile is not None
                         else math.inf)
        if not max_speed > 0:
            raise ValueError(f'max_speed must be > 0, got {max_speed!r}')
        self.max_speed = float(max_speed)
        self.io = IoTiming(self._ts, io_delay, io_jitter)
        self._one_u = np.zeros(1)
        self._one_l = np.zeros(1)
        self._buf = np.zeros((1, NX))
        self._sw_j = np.zeros(4, dtype=np.int64)     # the delayed float path's switches
        self._sw_v = np.zeros(4)

    @property
    def ts(self) -> float:
        return self._ts

    @property
    def nx(self) -> int:
        return NX

    def describe(self) -> str:
        d = self.drive
        return (f'physical PMSM drive: inner {d.inner_rate_hz:g} Hz, speed loop '
                f'{1 / d.t_speed:g} Hz, J={d.inertia:.4g} kg m^2, B={d.damping:.4g} N m s/rad, '
                f'Tc={d.coulomb:g} N m, I_max={d.current_limit:g} A')

    def initial_state(self, batch: int = 1) -> np.ndarray:
        """State at rest, ``(batch, nx)``."""
        return np.zeros((batch, NX))

    def command(self, u) -> tuple[np.ndarray, np.ndarray]:
        """DAC output for commands ``u`` [V]: ``(applied, clamped)``."""
        return dac(u, self.profile)

    def input_scalar(self, applied: float, load: float):
        """What the float path's ``measure_scalar``/``advance_scalar`` take as input."""
        return (float(applied), float(load))

    def _measure_v(self, v, rng):
        if self.noise_std > 0.0:
            if rng is None:
                raise ValueError('noise_std > 0 needs a numpy Generator rng')
            v = v + self.noise_std * rng.standard_normal(v.shape)
        return np.clip(adc(v, self.profile) * self.speed_per_volt, -self.max_speed,
                       self.max_speed)

    def measure(self, x: np.ndarray, u_eff=None,
                rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Measured speed of states ``x`` ``(B, nx)``: ``(speed [rad/s], v_ao [V])``."""
        y = np.asarray(x, dtype=float)[:, VAO].copy()
        return self._measure_v(y, rng), y

    def advance(self, x: np.ndarray, applied, load=0.0) -> np.ndarray:
        """State one loop period later under DAC output ``applied`` (B,) [V] and load
        ``load`` [N m]."""
        x = np.array(x, dtype=float, copy=True)
        b = x.shape[0]
        u = np.ascontiguousarray(np.broadcast_to(np.asarray(applied, dtype=float), (b,)))
        tl = np.ascontiguousarray(np.broadcast_to(np.asarray(load, dtype=float), (b,)))
        advance_kernel(x, u, tl, self.params)
        return x

    def step(self, x: np.ndarray, u, load=0.0, rng: np.random.Generator | None = None):
        """One sample: ``(speed, x_next, applied, clamped)`` as :meth:`Plant.step`."""
        x = np.asarray(x, dtype=float)
        u = np.broadcast_to(np.asarray(u, dtype=float), (x.shape[0],))
        applied, clamped = self.command(u)
        if self.io.active:
            raise ValueError('step() has no command history: with io_delay use simulate() '
                             'or advance_delayed_scalar()')
        speed, _ = self.measure(x, None, rng)
        return speed, self.advance(x, applied, load), applied, clamped

    # ---- batch-1 float path (the node): same kernel, same bits
    def command_scalar(self, u: float) -> tuple[float, bool]:
        """:meth:`command` for one command ``u`` [V]: ``(applied, clamped)``."""
        return dac_scalar(u, self.profile)

    def measure_scalar(self, x, u_in=None, rng: np.random.Generator | None = None) -> float:
        """Measured speed [rad/s] of one plant with state ``x`` (nx floats)."""
        y = float(x[VAO])
        if self.noise_std > 0.0:
            if rng is None:
                raise ValueError('noise_std > 0 needs a numpy Generator rng')
            y = y + self.noise_std * float(rng.standard_normal())
        y = adc_scalar(y, self.profile)
        return min(max(y * self.speed_per_volt, -self.max_speed), self.max_speed)

    def effort_scalar(self, x) -> float:
        """The motor's torque ``1.5 p psi i_q`` [N m] of one plant with state ``x``: what the
        drive reports as its active current, the ``effort`` of the speed samples."""
        return float(self.drive.kt_dq * x[IQ])

    def scalar_state(self) -> np.ndarray:
        """A state at rest for the float path: a float array (nx,), which
        :meth:`advance_scalar` and :meth:`advance_delayed_scalar` advance in place."""
        return np.zeros(NX)

    def warm_up(self) -> float:
        """Load (or compile) the kernels of the loop's path, :meth:`advance_scalar` and
        :meth:`advance_delayed_scalar`, on a scratch state; returns the seconds it took.

        A node calls it before its loop starts: the first call of a kernel loads numba and the
        machine code from the cache (about a second, several under load, longer when it must
        compile), and a loop that paid that at its first period would stall its readers."""
        t0 = time.monotonic()
        x = self.scalar_state()
        self.advance_scalar(x, (0.0, 0.0))
        self.advance_delayed_scalar(x, 0.0, [(0.0, 0.0)], 0.0)
        return time.monotonic() - t0

    def advance_scalar(self, x, u_in):
        """One loop period of one plant, ``u_in = (applied, load)``: a state array of
        :meth:`scalar_state` is advanced in place and returned (one kernel call, nothing
        allocated); nx floats of another kind give a new list."""
        if isinstance(x, np.ndarray):
            advance_one_kernel(x, float(u_in[0]), float(u_in[1]), self.params)
            return x
        buf = self._buf
        buf[0, :] = x
        self._one_u[0], self._one_l[0] = u_in
        advance_kernel(buf, self._one_u, self._one_l, self.params)
        return buf[0].tolist()

    def advance_delayed_scalar(self, x, start: float, switches: list[tuple[float, float]],
                               load: float):
        """One loop period of one plant through the I/O delay (as
        :meth:`Plant.advance_delayed_scalar`): returns ``(x_next, u_in)``; a state array of
        :meth:`scalar_state` is advanced in place (one kernel call)."""
        dt = self.drive.dt
        c = len(switches)
        if c > self._sw_j.size:
            self._sw_j = np.zeros(2 * c, dtype=np.int64)
            self._sw_v = np.zeros(2 * c)
        sw_j, sw_v = self._sw_j, self._sw_v
        for i, (tau, v) in enumerate(switches):
            sw_j[i] = switch_index(tau, dt)
            sw_v[i] = v
        end = switches[-1][1] if switches else start
        if isinstance(x, np.ndarray):
            advance_switch_one_kernel(x, float(start), sw_j, sw_v, c, float(load), self.params)
            return x, (float(end), float(load))
        buf = self._buf
        buf[0, :] = x
        advance_switch_one_kernel(buf[0], float(start), sw_j, sw_v, c, float(load),
                                  self.params)
        return buf[0].tolist(), (float(end), float(load))

    def simulate(self, u, load=None, x0=None, rng: np.random.Generator | None = None,
                 io_rng: np.random.Generator | None = None) -> PlantRun:
        """Simulate ``N`` samples of ``B`` plants (as :meth:`Plant.simulate`, through the I/O
        delay if any); ``speed_volts`` is the drive's analog speed output before noise and
        ADC."""
        u = np.asarray(u, dtype=float)
        squeeze = u.ndim == 1
        u2 = np.atleast_2d(u)
        b, n = u2.shape
        load2 = np.zeros_like(u2) if load is None else np.ascontiguousarray(np.broadcast_to(
            np.asarray(load, dtype=float).reshape((1, -1) if squeeze else np.shape(load)),
            u2.shape))
        x = self.initial_state(b) if x0 is None else np.array(x0, dtype=float, copy=True)
        if x.shape != (b, NX):
            raise ValueError(f'x0 must have shape {(b, NX)}, got {x.shape}')
        applied, clamped = self.command(u2)
        y = np.empty_like(u2)
        if self.io.active:
            sch = schedule(self.io, applied, io_rng)
            sw_j = np.ascontiguousarray(switch_index(sch.tau, self.drive.dt))
            simulate_switch_kernel(x, np.ascontiguousarray(sch.start), sw_j,
                                   np.ascontiguousarray(sch.value), sch.count,
                                   np.ascontiguousarray(load2), self.params, y)
        else:
            simulate_kernel(x, np.ascontiguousarray(applied), load2, self.params, y)
        return measured_run(self, y, applied, clamped, x, rng, squeeze)
