"""Simulated drive: the identified PMSM + drive model with load, noise and converter effects.

Model (paper, eq. 3 and Table 1; by default the drive profile's nominal model,
``pmsm_common.drive.DRIVE.model``), command volts to speed-volts::

    W(s) / V(s) = k / (a s^2 + b s + c)      (k, a, b, c: the profile's ``model``)

or any proper ``num/den``, discretized with a zero-order hold at the loop period ``ts`` through
``pmsm_identification.lti`` (``x[n+1] = Ad x[n] + Bd u_eff[n]``, ``y[n] = Cd x[n] + Dd
u_eff[n]``). One sample of the plant, for a batch of ``B`` plants with state ``x`` ``(B, nx)``::

    u_dac   = DAC(u)                         clamp to [ao_min, ao_max], 12-bit quantization
    u_eff   = u_dac - g_L * T_L              load torque T_L [N m] referred to the input
    y       = Cd x + Dd u_eff                speed signal [speed-V]
    v_meas  = ADC(y + n),  n ~ N(0, s^2)     seeded noise [speed-V], +-10 V 12-bit ADC
    omega   = clip(v_meas * speed_per_volt, -max_speed, max_speed)     [rad/s]
    x       = Ad x + Bd u_eff

With an I/O delay (``io_delay``, ``io_jitter``: :mod:`pmsm_daq_bridge.io_delay`) the command
of sample ``n`` reaches the input at ``t_n + d_n``, so within a period the input switches from
the command in effect to the new one at the offset ``tau`` of its arrival. The zero-order hold
splits there: with ``Gamma(s) = int_0^s e^{A r} dr B`` and ``Ad(s) = e^{A s}``, the state
moves over ``tau`` under the old input and over ``ts - tau`` under the new one::

    x = Ad x + B_old u_old + B_new u_new,   B_old = Ad(ts - tau) Gamma(tau),
                                            B_new = Gamma(ts - tau)

Without jitter ``tau`` is the same every period and both are discretized once; with jitter
each switch costs one ``Gamma(ts - tau)`` (``x = Ad x + Bd u_start + sum_i Gamma(ts - tau_i)
(u_i - u_{i-1})``, the same update written per switch), evaluated in the modal form of ``A``
(a few complex exponentials; a matrix exponential when ``A`` is not diagonalizable) on
floats, row by row in :meth:`Plant.simulate` too, so the node and ``simulate`` agree bit for
bit. The load is not delayed (it acts on
the shaft), and ``Dd`` multiplies the input in effect just before the sample instant.

Load gain ``g_L`` [V per N m] (derivation, Table 3 of the paper). Motor and gear unit referred
to the motor shaft have viscous damping ``B = B_m + B_g / N^2 = 3.5e-4 + 509 / 105.28^2 =
0.04627 N m s/rad``. A steady load torque ``T_L`` lowers the shaft speed by ``T_L / B``
[rad/s]. The identified model has static gain ``G0 = k / c = 0.9726`` speed-V per V, i.e.
``G0 * speed_per_volt = 30.56`` rad/s per command volt. The input voltage that produces the
same steady speed drop is therefore::

    g_L = 1 / (B * G0 * speed_per_volt) = 0.7073 V per N m     (DRIVE.load_gain)

so the rated standstill torque ``M_0 = 1 N m`` costs about 0.71 V of command (21.6 rad/s,
206 rpm of speed) until the controller compensates. Entering at the input, the load passes
through the same (identified) dynamics as the command: this is the model the paper's drive
experiments can support, since its Table 1 model lumps drive, motor and load.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from pmsm_common.drive import DRIVE, load_gain
from pmsm_identification.lti import DiscreteModel, discretize, tf_to_ss

from pmsm_daq_bridge.daq_profile import CONVERTERS, IDEAL, DaqProfile, adc, dac
from pmsm_daq_bridge.io_delay import IoTiming, schedule

__all__ = ['Plant', 'PlantRun', 'derived_load_gain']

_SERIES = 1e-5      # |lambda s| below which (e^z - 1)/lambda is summed as a series


class _ModalGamma:
    """``Gamma(s) = int_0^s e^{A r} dr B`` on Python floats for a diagonalizable ``A``::

        Gamma(s) = sum_i v_i w_i (e^{lambda_i s} - 1) / lambda_i,   A = V diag(lambda) V^-1,
                                                                   w = V^-1 B

    (``s`` for a pole at the origin; a short series for ``|lambda s| < 1e-5``): a few complex
    exponentials per call instead of a matrix exponential. ``None`` from :meth:`build` when
    ``A`` is not safely diagonalizable (repeated poles, an ill-conditioned eigenbasis)."""

    def __init__(self, lam, vw) -> None:
        self.lam = [complex(v) for v in lam]
        self.vw = [[complex(v) for v in row] for row in vw]

    @classmethod
    def build(cls, a: np.ndarray, b: np.ndarray) -> _ModalGamma | None:
        lam, v = np.linalg.eig(a)
        if not np.all(np.isfinite(lam)) or np.linalg.cond(v) > 1e6:
            return None
        w = np.linalg.solve(v, b.astype(complex))
        return cls(lam, v * w[None, :])

    def __call__(self, s: float) -> list[float]:
        g = []
        for lam in self.lam:
            z = lam * s
            g.append(s * (1.0 + z * (0.5 + z / 6.0)) if abs(z) < _SERIES
                     else (cmath.exp(z) - 1.0) / lam)
        out = []
        for row in self.vw:
            acc = row[0] * g[0]
            for i in range(1, len(g)):
                acc = acc + row[i] * g[i]
            out.append(acc.real)
        return out


def derived_load_gain(num=DRIVE.model.num, den=DRIVE.model.den,
                      speed_per_volt: float = DRIVE.speed_per_volt) -> float:
    """Load gain ``g_L`` [V/(N m)] of a model with the drive profile's motor (Table 3):
    :func:`pmsm_common.drive.load_gain` (ValueError without a finite non-zero static gain)."""
    return load_gain(num, den, speed_per_volt, DRIVE.motor)


def _dot(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``x @ c`` for ``x`` (B, nx), summed in a fixed order: every row's result is the same
    bits whatever the batch size (a BLAS product may pick other kernels for other sizes)."""
    y = x[:, 0] * c[0]
    for j in range(1, c.shape[0]):
        y = y + x[:, j] * c[j]
    return y


def _advance(x: np.ndarray, ad: np.ndarray, bd: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``x @ ad.T + u[:, None] * bd`` with the fixed summation order of :func:`_dot`."""
    out = np.empty_like(x)
    for i in range(ad.shape[0]):
        out[:, i] = _dot(x, ad[i]) + u * bd[i]
    return out


def measured_run(plant, y: np.ndarray, applied: np.ndarray, clamped: np.ndarray,
                 x: np.ndarray, rng, squeeze: bool) -> PlantRun:
    """The speed signal path of a whole simulated run (both plants): seeded noise on the
    model output ``y`` (B, N) [speed-V], the ADC, the speed scaling and clamp, as a
    :class:`PlantRun` (1-D arrays when ``squeeze``). ``plant`` supplies ``noise_std``,
    ``profile``, ``speed_per_volt``, ``max_speed`` and ``ts``."""
    b, n = y.shape
    v = y
    if plant.noise_std > 0.0:
        if rng is None:
            raise ValueError('noise_std > 0 needs a numpy Generator rng')
        # (N, B) draws fill the stream in the order of N successive (B,) draws.
        v = y + plant.noise_std * rng.standard_normal((n, b)).T
    speed = np.clip(adc(v, plant.profile) * plant.speed_per_volt, -plant.max_speed,
                    plant.max_speed)
    if squeeze:
        return PlantRun(np.arange(n) * plant.ts, speed[0], y[0], applied[0], clamped[0], x)
    return PlantRun(time=np.arange(n) * plant.ts, speed=speed, speed_volts=y,
                    applied=applied, clamped=clamped, x_final=x)


@dataclass(frozen=True)
class PlantRun:
    """Result of :meth:`Plant.simulate` (arrays ``(B, N)`` unless noted).

    Attributes
    ----------
    time : ndarray (N,) [s]
    speed : ndarray [rad/s]      measured speed after noise, ADC and clamp
    speed_volts : ndarray [V]    noiseless model output ``y``
    applied : ndarray [V]        voltage after the DAC
    clamped : ndarray of bool    command was clamped
    x_final : ndarray (B, nx)    state after the last sample
    """

    time: np.ndarray
    speed: np.ndarray
    speed_volts: np.ndarray
    applied: np.ndarray
    clamped: np.ndarray
    x_final: np.ndarray


class Plant:
    """Batched simulated drive (see the module docstring for the equations).

    Parameters
    ----------
    num, den : sequence of float
        Continuous model, command V to speed-V (default: the drive profile's, Table 1).
    ts : float > 0 [s]
        Loop period (ZOH; default the drive profile's).
    speed_per_volt : float > 0 [rad/s per V]
        Default the drive profile's.
    load_gain : float >= 0 [V per N m], optional
        ``g_L``; derived from the model and Table 3 when omitted (:func:`derived_load_gain`).
    noise_std : float >= 0 [speed-V]
        Standard deviation of the measurement noise added before the ADC.
    profile : DaqProfile or None
        Converter profile (default the drive profile's converters; None: ideal converters, no
        clamp).
    max_speed : float > 0 [rad/s], optional
        Clamp of the reported speed (default ``ai_max * speed_per_volt`` of the profile, or
        none without a profile).
    io_delay, io_jitter : float >= 0 [s]
        I/O delay of the commands and its uniform spread (``io_jitter <= io_delay``; see the
        module docstring). Default 0: the plain zero-order hold, bit for bit.

    The plant holds no state: ``x`` goes in and comes out (``lfilter``-with-``zi`` style).
    Noise is drawn from a caller-owned ``numpy.random.Generator``, one ``(B,)`` draw per
    sample, so a whole-trajectory simulation and repeated single steps agree exactly.
    :class:`pmsm_daq_bridge.physical.PhysicalPlant` has the same interface.
    """

    kind = 'lti'

    def __init__(self, num=DRIVE.model.num, den=DRIVE.model.den, ts: float = DRIVE.ts, *,
                 speed_per_volt: float = DRIVE.speed_per_volt, load_gain: float | None = None,
                 noise_std: float = 0.0, profile: DaqProfile | None = CONVERTERS,
                 max_speed: float | None = None, io_delay: float = 0.0,
                 io_jitter: float = 0.0) -> None:
        if not (math.isfinite(speed_per_volt) and speed_per_volt > 0):
            raise ValueError(f'speed_per_volt must be > 0, got {speed_per_volt!r}')
        if not (math.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f'noise_std must be >= 0, got {noise_std!r}')
        self.model: DiscreteModel = discretize(num, den, ts)
        self.speed_per_volt = float(speed_per_volt)
        if load_gain is None:
            load_gain = derived_load_gain(num, den, speed_per_volt)
        if not (math.isfinite(load_gain) and load_gain >= 0):
            raise ValueError(f'load_gain must be >= 0, got {load_gain!r}')
        self.load_gain = float(load_gain)
        self.noise_std = float(noise_std)
        self.profile = IDEAL if profile is None else profile
        if max_speed is None:
            max_speed = (self.profile.ai_max * self.speed_per_volt if profile is not None
                         else math.inf)
        if not max_speed > 0:
            raise ValueError(f'max_speed must be > 0, got {max_speed!r}')
        self.max_speed = float(max_speed)
        self.io = IoTiming(self.model.ts, io_delay, io_jitter)
        if self.io.active:
            # the continuous realization discretize() used (same state coordinates)
            a, b, _, _ = tf_to_ss(num, den)
            n = a.shape[0]
            self._aug = np.zeros((n + 1, n + 1))
            self._aug[:n, :n] = a
            self._aug[:n, n] = b[:, 0]
            self._modal = _ModalGamma.build(a, b[:, 0])
            f = self.io.frac
            if f == 0.0:        # whole periods: the switch is at the period's start
                self._b_old, self._b_new = np.zeros(n), self.model.bd.copy()
            else:
                e_new = scipy.linalg.expm(self._aug * (self.model.ts - f))
                self._b_new = e_new[:n, n].copy()
                self._b_old = e_new[:n, :n] @ self.gamma(f)

    @property
    def ts(self) -> float:
        """Sampling period [s]."""
        return self.model.ts

    def gamma(self, s):
        """``Gamma(s) = int_0^s e^{A r} dr B`` [state per V] for ``s`` [s] (scalar: (nx,);
        array (...): (..., nx)), from the augmented matrix exponential (one per value)."""
        n = self.nx
        if np.ndim(s) == 0:
            return scipy.linalg.expm(self._aug * float(s))[:n, n].copy()
        s = np.asarray(s, dtype=float)
        return scipy.linalg.expm(self._aug * s[..., None, None])[..., :n, n]

    def _gamma_floats(self, s: float) -> list[float]:
        """:meth:`gamma` of one value as floats, the modal form when ``A`` allows it (what
        a jittered switch costs per sample)."""
        if self._modal is not None:
            return self._modal(s)
        return self.gamma(s).tolist()

    @property
    def nx(self) -> int:
        return self.model.nx

    def initial_state(self, batch: int = 1) -> np.ndarray:
        """State at rest, ``(batch, nx)``."""
        return self.model.initial_state(batch)

    def steady_state(self, u0, batch: int = 1) -> np.ndarray:
        """State at rest under a constant effective input ``u0`` [V]."""
        return self.model.steady_state(u0, batch)

    def command(self, u) -> tuple[np.ndarray, np.ndarray]:
        """DAC output for commands ``u`` [V]: ``(applied, clamped)``."""
        return dac(u, self.profile)

    def effective_input(self, applied, load=0.0) -> np.ndarray:
        """``u_eff = applied - g_L * load`` [V] for a load torque ``load`` [N m]."""
        return np.asarray(applied, dtype=float) - self.load_gain * np.asarray(load, dtype=float)

    def measure(self, x: np.ndarray, u_eff=0.0,
                rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Measured speed of states ``x`` ``(B, nx)``.

        Returns
        -------
        speed : ndarray (B,) [rad/s]
            After noise, ADC and speed clamp.
        y : ndarray (B,) [speed-V]
            Noiseless model output.
        """
        y = _dot(x, self.model.cd) + self.model.dd * np.asarray(u_eff, dtype=float)
        v = y
        if self.noise_std > 0.0:
            if rng is None:
                raise ValueError('noise_std > 0 needs a numpy Generator rng')
            v = y + self.noise_std * rng.standard_normal(y.shape)
        v = adc(v, self.profile)
        speed = np.clip(v * self.speed_per_volt, -self.max_speed, self.max_speed)
        return speed, y

    def advance(self, x: np.ndarray, u_eff) -> np.ndarray:
        """State one period later under effective input ``u_eff`` (B,) [V]."""
        return _advance(x, self.model.ad, self.model.bd, np.asarray(u_eff, dtype=float))

    def step(self, x: np.ndarray, u, load=0.0, rng: np.random.Generator | None = None):
        """One sample ``n``: command ``u[n]`` (B,) [V] held over ``[n ts, (n+1) ts)`` (no I/O
        delay: a delayed plant needs the commands' history, :meth:`simulate` or the node).

        Returns
        -------
        speed : ndarray (B,) [rad/s]     measurement at ``n ts``
        x_next : ndarray (B, nx)
        applied : ndarray (B,) [V]       DAC output
        clamped : ndarray (B,) of bool
        """
        if self.io.active:
            raise ValueError('step() has no command history: with io_delay use simulate() '
                             'or advance_delayed_scalar()')
        x = np.asarray(x, dtype=float)
        u = np.broadcast_to(np.asarray(u, dtype=float), (x.shape[0],))
        applied, clamped = self.command(u)
        u_eff = self.effective_input(applied, load)
        speed, _ = self.measure(x, u_eff, rng)
        return speed, self.advance(x, u_eff), applied, clamped

    # ---- batch-1 fast path on Python floats (the live node): the same operations in the same
    # order as the array methods, hence the same bits, at a fraction of numpy's call cost.
    def _scalar_constants(self):
        c = getattr(self, '_sc', None)
        if c is None:
            m, pr = self.model, self.profile
            c = self._sc = (m.cd.tolist(), m.ad.tolist(), m.bd.tolist(), float(m.dd),
                            pr.ao_lsb, pr.ai_lsb, float(2**pr.ao_bits - 1),
                            float(2**pr.ai_bits - 1))
        return c

    def command_scalar(self, u: float) -> tuple[float, bool]:
        """:meth:`command` for one command ``u`` [V]: ``(applied, clamped)``."""
        pr = self.profile
        _, _, _, _, ao_lsb, _, ao_top, _ = self._scalar_constants()
        v = float(u)
        clamped = False
        if pr.ao_clamp:
            v = min(max(v, pr.ao_min), pr.ao_max)
            clamped = v != u
        if pr.ao_quantize:
            code = float(round((v - pr.ao_min) / ao_lsb))
            if pr.ao_clamp:
                code = min(max(code, 0.0), ao_top)
            v = pr.ao_min + code * ao_lsb
        return v, clamped

    def describe(self) -> str:
        """One line for the node's start-up log."""
        return (f'LTI model num={self.model.num.tolist()} den={self.model.den.tolist()} '
                f'load_gain={self.load_gain:.4g} V/(N m)')

    def input_scalar(self, applied: float, load: float) -> float:
        """The input of the float path for DAC output ``applied`` [V] and load ``load``
        [N m]: ``u_eff = applied - g_L load`` (what :meth:`measure_scalar` and
        :meth:`advance_scalar` take)."""
        return applied - self.load_gain * load

    def measure_scalar(self, x: list[float], u_eff: float = 0.0,
                       rng: np.random.Generator | None = None) -> float:
        """:meth:`measure` for one plant with state ``x`` (list of nx floats): speed [rad/s]."""
        cd, _, _, dd, _, ai_lsb, _, ai_top = self._scalar_constants()
        y = x[0] * cd[0]
        for j in range(1, len(cd)):
            y = y + x[j] * cd[j]
        y = y + dd * u_eff
        if self.noise_std > 0.0:
            if rng is None:
                raise ValueError('noise_std > 0 needs a numpy Generator rng')
            y = y + self.noise_std * float(rng.standard_normal())
        pr = self.profile
        if pr.ai_quantize:
            code = min(max(float(round((y - pr.ai_min) / ai_lsb)), 0.0), ai_top)
            y = pr.ai_min + code * ai_lsb
        return min(max(y * self.speed_per_volt, -self.max_speed), self.max_speed)

    def scalar_state(self) -> list[float]:
        """A state at rest for the float path (nx floats)."""
        return [0.0] * self.nx

    def advance_scalar(self, x: list[float], u_eff: float) -> list[float]:
        """:meth:`advance` for one plant with state ``x`` (list of nx floats)."""
        _, ad, bd, _, _, _, _, _ = self._scalar_constants()
        out = []
        for i, row in enumerate(ad):
            v = x[0] * row[0]
            for j in range(1, len(row)):
                v = v + x[j] * row[j]
            out.append(v + u_eff * bd[i])
        return out

    def _delay_constants(self):
        c = getattr(self, '_dc', None)
        if c is None:
            c = self._dc = (self._b_old.tolist(), self._b_new.tolist())
        return c

    def advance_delayed_scalar(self, x: list[float], start: float,
                               switches: list[tuple[float, float]],
                               load: float) -> tuple[list[float], float]:
        """One period of one plant through the I/O delay: DAC outputs ``start`` [V] in effect
        at the period's start and ``switches`` ``[(tau [s], applied [V]), ...]`` (a
        :class:`~pmsm_daq_bridge.io_delay.CommandDelay` period), load ``load`` [N m].

        Returns the next state and the input in effect at the period's end (what
        :meth:`measure_scalar` takes for the next sample)."""
        _, ad, bd, _, _, _, _, _ = self._scalar_constants()
        gl = self.load_gain * load
        u0 = start - gl
        nx = len(ad)
        if self.io.jitter == 0.0 and switches:
            # one switch, at the fixed offset: the two discretizations over f and ts - f
            b_old, b_new = self._delay_constants()
            v = switches[0][1] - gl
            out = []
            for i, row in enumerate(ad):
                s = x[0] * row[0]
                for j in range(1, nx):
                    s = s + x[j] * row[j]
                out.append(s + u0 * b_old[i] + v * b_new[i])
            return out, v
        out = self.advance_scalar(x, u0)
        prev, ts = start, self.ts
        for tau, v in switches:
            g = self._gamma_floats(ts - tau)
            dv = v - prev
            out = [out[i] + g[i] * dv for i in range(nx)]
            prev = v
        return out, prev - gl

    def simulate(self, u, load=None, x0=None, rng: np.random.Generator | None = None,
                 io_rng: np.random.Generator | None = None) -> PlantRun:
        """Simulate ``N`` samples of ``B`` plants (through the I/O delay, if any).

        Parameters
        ----------
        u : array_like (B, N) or (N,) [V]
            Commands.
        load : array_like broadcastable to ``u`` [N m], optional
        x0 : array_like (B, nx), optional
            Initial state (at rest by default).
        rng : numpy.random.Generator, optional
            Needed when ``noise_std > 0``.
        io_rng : numpy.random.Generator, optional
            The I/O jitter's draws, needed when ``io_jitter > 0`` (one ``(B,)`` draw per
            sample, as the node draws them).
        """
        u = np.asarray(u, dtype=float)
        squeeze = u.ndim == 1
        u2 = np.atleast_2d(u)
        b, n = u2.shape
        load2 = np.zeros_like(u2) if load is None else np.broadcast_to(
            np.asarray(load, dtype=float).reshape((1, -1) if squeeze else np.shape(load)),
            u2.shape)
        x = self.initial_state(b) if x0 is None else np.array(x0, dtype=float, copy=True)
        if x.shape != (b, self.nx):
            raise ValueError(f'x0 must have shape {(b, self.nx)}, got {x.shape}')
        applied, clamped = self.command(u2)
        u_eff = self.effective_input(applied, load2)
        cd, dd, ad, bd = self.model.cd, self.model.dd, self.model.ad, self.model.bd
        y = np.empty_like(u2)
        if self.io.active:
            x = self._simulate_delayed(x, applied, load2, io_rng, y)
            return measured_run(self, y, applied, clamped, x, rng, squeeze)
        for k in range(n):
            uk = u_eff[:, k]
            y[:, k] = _dot(x, cd) + dd * uk
            x = _advance(x, ad, bd, uk)
        return measured_run(self, y, applied, clamped, x, rng, squeeze)

    def _simulate_delayed(self, x, applied, load, io_rng, y) -> np.ndarray:
        """The loop of :meth:`simulate` through the delay line (``y`` filled in place); the
        same operations in the same order as :meth:`advance_delayed_scalar`."""
        sch = schedule(self.io, applied, io_rng)
        cd, dd, ad, bd = self.model.cd, self.model.dd, self.model.ad, self.model.bd
        gl = self.load_gain * load
        start = sch.start - gl
        ts = self.ts
        fixed = self.io.jitter == 0.0
        for k in range(applied.shape[1]):
            u0 = start[:, k]
            y[:, k] = _dot(x, cd) + dd * u0
            if fixed and sch.count[0, k]:
                v = sch.value[:, k, 0] - gl[:, k]
                out = np.empty_like(x)
                for i in range(ad.shape[0]):
                    out[:, i] = _dot(x, ad[i]) + u0 * self._b_old[i] + v * self._b_new[i]
                x = out
                continue
            x = _advance(x, ad, bd, u0)
            if not fixed:
                # one Gamma per switch, row by row on floats: the node's operations exactly
                for r in np.flatnonzero(sch.count[:, k]):
                    prev = float(sch.start[r, k])
                    row = x[r].tolist()
                    for s in range(int(sch.count[r, k])):
                        g = self._gamma_floats(ts - float(sch.tau[r, k, s]))
                        v = float(sch.value[r, k, s])
                        dv = v - prev
                        row = [row[i] + g[i] * dv for i in range(len(row))]
                        prev = v
                    x[r] = row
        return x
