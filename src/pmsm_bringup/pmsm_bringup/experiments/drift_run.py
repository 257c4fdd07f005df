"""A drive that changes while it runs, offline: the closed loop of the drift watch's tests and
bench (doc/drift.md).

The loop is :class:`~pmsm_bringup.experiments.commissioning.SimulatedPlantIO` on a
:class:`~pmsm_bringup.experiments.commissioning.SimDrive` (the controller's own per-sample
handling on the plant, sample by sample as ``sim_plant`` runs it); at ``t_change`` the drive
becomes another variant of itself (``changes`` to its :class:`~pmsm_daq_bridge.physical.
PhysicalDrive`, e.g. ``{'j_load': 3e-3}``: the load inertia x3) and carries on from its state
(the state layout of every variant is the same). The reference is the drive at work: the
operating point ``r0`` with steps of ``+-step`` every ``hold`` s (:func:`work_reference`), so
the loop's own moves excite it; ``dither`` [V] adds a bounded pseudo-random binary signal to
the command (off by default, as on a real drive).

No rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pmsm_common.drive import DRIVE
from pmsm_common.paper_tests import NORMAL_LOAD

__all__ = ['DriftRun', 'work_reference', 'drift_run', 'dither_signal', 'drive_model',
           'static_gain', 'R0', 'GAINS']

R0 = 2.0 * DRIVE.speed_per_volt
"""The operating point [rad/s]: the paper's 2 V of speed signal."""
GAINS = {'kp': 0.005, 'ki': 1.0, 'kd': 0.0}
"""PI gains of the runs: 12.8 dB / 89 deg on the nominal drive's small-signal model, 1.9 dB /
20 deg once its load inertia is x3 (still stable, no longer acceptable)."""


@dataclass
class DriftRun:
    """A closed-loop record, one entry per sample: time, reference, command (the DAC output),
    speed, torque (the drive's active current as torque, ``JointState.effort``)."""

    t: np.ndarray
    r: np.ndarray
    u: np.ndarray
    y: np.ndarray
    effort: np.ndarray
    ts: float
    t_change: float


def work_reference(n: int, ts: float, r0: float = R0, step: float = 0.1,
                   hold: float = 0.5, first: float = 0.25) -> np.ndarray:
    """``r0`` with a step of ``+-step r0`` at ``first`` and then every ``hold`` s [rad/s]."""
    t = np.arange(n) * ts
    k = np.floor((t - first) / hold)
    return np.where(t < first, r0, r0 * (1.0 + step * np.where(k % 2 == 0, 1.0, -1.0)))


def dither_signal(n: int, amplitude: float, seed: int = 0, hold: int = 5) -> np.ndarray:
    """A pseudo-random binary dither of ``+-amplitude`` [V], each level held ``hold``
    samples (0 everywhere for ``amplitude`` 0)."""
    if amplitude < 0:
        raise ValueError(f'dither amplitude {amplitude!r} must be >= 0 V')
    if amplitude == 0:
        return np.zeros(n)
    levels = np.random.default_rng(seed).integers(0, 2, size=n // hold + 1) * 2.0 - 1.0
    return amplitude * np.repeat(levels, hold)[:n]


def drift_run(changes: dict | None = None, t_change: float = 5.0, duration: float = 20.0,
              gains: dict | None = None, drive=None, seed: int = 0, dither: float = 0.0,
              reference: np.ndarray | None = None, load: float = NORMAL_LOAD,
              noise_std: float = 0.0) -> DriftRun:
    """The closed loop on the physical drive model, the drive changed at ``t_change``.

    Parameters
    ----------
    changes : dict, optional
        Fields of :class:`~pmsm_daq_bridge.physical.PhysicalDrive` that change at
        ``t_change`` (None or empty: a steady run).
    t_change, duration : float [s]
    gains : dict, optional
        The controller's gains (default :data:`GAINS`, mode pid).
    drive : PhysicalDrive, optional
        The drive before the change (default the packaged one).
    dither : float >= 0 [V]
        Amplitude of :func:`dither_signal` added to the command.
    """
    from pmsm_controller.speed_controller import SpeedController
    from pmsm_daq_bridge.physical import PhysicalPlant, load_physical_drive

    from .commissioning import SimDrive, SimulatedPlantIO

    d0 = load_physical_drive() if drive is None else drive
    ts = DRIVE.ts
    plant0 = PhysicalPlant(d0, ts=ts, noise_std=noise_std)
    plant1 = (PhysicalPlant(d0.with_(**changes), ts=ts, noise_std=noise_std) if changes
              else plant0)
    n = int(round(duration / ts))
    k_change = int(round(t_change / ts))
    r = work_reference(n, ts) if reference is None else np.asarray(reference, dtype=float)
    dith = dither_signal(n, dither, seed)
    sim = SimDrive(plant0, load=load, seed=seed)
    values = {**SpeedController().values, **(gains or GAINS), 'mode': 'pid'}
    io = SimulatedPlantIO(sim, values)
    # settle at the operating point first (the run starts from a running drive)
    io.loop(np.full(int(round(1.0 / ts)), r[0]))
    y, u, e = np.empty(n), np.empty(n), np.empty(n)
    ctl = io.ctl
    ref = None
    for k in range(n):
        if k == k_change:
            sim.plant = plant1
        if r[k] != ref:
            ref = float(r[k])
            ctl.on_reference(ref)
        y[k], e[k] = sim.sample()
        out = ctl.on_sample(io.k * ts, y[k], io.k * ts)
        u[k] = sim.command((0.0 if out is None else float(out)) + dith[k])
        io.k += 1
    return DriftRun(np.arange(n) * ts, r, u, y, e, ts, t_change)


def drive_model(drive) -> dict:
    """The drive's own small-signal model (:func:`pmsm_daq_bridge.physical.small_signal_tf`)
    in rad/s per V, as a model dict as :mod:`pmsm_identification.modelio` holds one: what a
    perfect identification would hand the watch (order 9; the watch and the refit realize it
    from its zeros and poles)."""
    from pmsm_daq_bridge.physical import small_signal_tf

    num, den = small_signal_tf(drive)
    return {'num': [float(v) * DRIVE.speed_per_volt for v in num],
            'den': [float(v) for v in den], 'delay_s': 0.0, 'ts': DRIVE.ts}


def static_gain(zpk) -> float:
    """``G(0)`` of a zeros-poles-gain model."""
    return float(np.real(zpk.gain * np.prod(-np.asarray(zpk.zeros, dtype=complex))
                         / np.prod(-np.asarray(zpk.poles, dtype=complex))))
