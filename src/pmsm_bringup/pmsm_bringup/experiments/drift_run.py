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


def drift_scenario(changes: dict | None = None, t_change: float = 5.0,
                   duration: float = 20.0, window: float = 2.0, noise_std: float = 0.005,
                   tuner_settings: dict | None = None, seed: int = 0) -> dict:
    """What the drift watch does with a drive that changes, offline and end to end.

    1. The nominal drive identified as the identification node does it
       (:func:`~pmsm_bringup.experiments.commissioning.identify_drive`): the watched model.
    2. :func:`drift_run` with the change at ``t_change`` under :data:`GAINS`, watched
       (:class:`pmsm_identification.drift.DriftWatch`, 50 samples at a time as the node).
    3. Re-identified from ``window`` s of the loop after the alarm
       (:func:`pmsm_identification.drift.refit_window`), against the changed drive's own
       small-signal model (static gain, dominant pole).
    4. Retuned on the re-identified model (the tuner of ``pmsm tune``) and verified on the
       changed drive (:func:`pmsm_acs_tuner.commission.verify_gains`); the margins of the
       gains in force on the changed drive's small-signal model, before and after.
    5. Test 1 with the gains in force: on the nominal drive before, on the changed one after.

    Returns a dict of the figures (seconds, fractions, dB, degrees; see the keys).
    """
    from pmsm_acs_tuner.commission import verify_gains
    from pmsm_acs_tuner.margins import loop_margins, sample_model
    from pmsm_acs_tuner.tuner import tuner_from_parameters
    from pmsm_common.paper_tests import make_experiment
    from pmsm_controller.speed_controller import SpeedController
    from pmsm_daq_bridge.physical import (
        PhysicalPlant,
        load_physical_drive,
        small_signal_ss,
        small_signal_zpk,
    )
    from pmsm_identification.drift import DriftWatch, dominant_pole, refit_window

    from pmsm_identification import modelio

    from .commissioning import SimDrive, SimulatedPlantIO, identify_drive, paper_test

    changes = changes or {'j_load': 3e-3}
    d0 = load_physical_drive()
    d1 = d0.with_(**changes)
    ts = DRIVE.ts
    out: dict = {}
    summ, _res, _rec = identify_drive(SimDrive(PhysicalPlant(d0, ts=ts), seed=seed))
    tp = modelio.tuner_parameters(summ)
    model = (tp['model.num'], tp['model.den'])
    delay = max(tp['model.delay'], 0.0)
    out['model'] = {'name': summ['best'], 'num': tp['model.num'], 'den': tp['model.den'],
                    'delay_s': delay}
    p0 = dominant_pole(np.roots(tp['model.den']))
    out['model_pole'] = [p0.real, p0.imag]
    run = drift_run(changes, t_change=t_change, duration=duration, noise_std=noise_std,
                    seed=seed)
    w = DriftWatch(model, ts, delay)
    for c in range(0, run.y.size, 50):
        w.update(run.u[c:c + 50], run.y[c:c + 50])
    out['calibrated'] = bool(w.calibrated)
    if not w.alarm[0]:
        out['detect_s'] = None
        return out
    ch = w.change(0)
    out['detect_s'] = ch.alarm_s - t_change
    out['change'] = ch.as_dict()
    a = int(w.alarm_n[0])
    b = a + int(round(window / ts))
    reid = refit_window(model[0], model[1], delay, ts, run.u[a:b], run.y[a:b])
    z1 = small_signal_zpk(d1)
    g1 = static_gain(z1) * DRIVE.speed_per_volt
    p1 = dominant_pole(z1.poles)
    q = complex(*reid['dominant_pole'])
    out['reid'] = reid
    out['gain_error'] = abs(reid['static_gain'] / g1 - 1.0)
    out['pole_error'] = abs(q - p1) / abs(p1)
    # retune on the re-identified model, verify on the changed drive
    ref = float(make_experiment(1, DRIVE.speed_per_volt).reference)
    params = {'model.num': reid['num'], 'model.den': reid['den'],
              'model.delay': reid['delay_s'], 'target': 'pid', 'loop.ts': ts,
              'loop.reference': ref, **(tuner_settings or {})}
    tuner = tuner_from_parameters(params)
    result = tuner.tune(pareto=False)
    base = {**SpeedController().values, **GAINS, 'mode': 'pid'}
    io = SimulatedPlantIO(SimDrive(PhysicalPlant(d1, ts=ts), seed=seed), base)
    ver = verify_gains(tuner, result.gains, base, io)
    out['retune'] = {'gains': result.gains, 'verdict': ver['verdict'], 'reason': ver['reason'],
                     'gains_in_force': ver['gains']}
    final = ver['gains'] if ver['verdict'] != 'rolled_back' else GAINS
    plant1 = sample_model(small_signal_ss(d1).scaled(DRIVE.speed_per_volt), ts,
                          DRIVE.timing.io_delay_s)
    tau = float(base['d_filter_tau'])

    def margins(g):
        m = loop_margins(plant1, g.get('kp', 0.0), g.get('ki', 0.0), g.get('kd', 0.0), tau)
        return {'gain_margin_db': m.gain_margin_db, 'phase_margin_deg': m.phase_margin_deg,
                'stable': bool(m.stable)}

    out['margins_before'] = margins(GAINS)
    out['margins_after'] = margins(final)

    def test1(drive, gains):
        return paper_test(PhysicalPlant(drive, ts=ts), {**base, **gains, 'mode': 'pid'}, 1,
                          seed)['settling_time']

    out['test1_settling_before'] = test1(d0, GAINS)
    out['test1_settling_after'] = test1(d1, final)
    out['test1_settling_after_old_gains'] = test1(d1, GAINS)
    return out


def false_alarms(duration: float = 600.0, noise_std: float = 0.005, seed: int = 2,
                 chunk: float = 60.0) -> dict:
    """A steady drive watched for ``duration`` s (the drive's own small-signal model as the
    watched one; :func:`drift_run` in pieces of ``chunk`` s carrying the drive on): the
    alarms (each rearms the watch, as the node does), the samples watched."""
    from pmsm_daq_bridge.physical import load_physical_drive
    from pmsm_identification.drift import DriftWatch

    m = drive_model(load_physical_drive())
    w = DriftWatch((m['num'], m['den']), DRIVE.ts, m['delay_s'])
    run = drift_run(None, duration=duration, noise_std=noise_std, seed=seed)
    alarms = 0
    step = 50
    for c in range(0, run.y.size, step):
        w.update(run.u[c:c + step], run.y[c:c + step])
        if w.alarm[0]:
            alarms += 1
            w.rearm()
    return {'alarms': alarms, 'seconds': run.y.size * DRIVE.ts, 'h': w.h,
            'arl_s': w.settings.arl_s}
