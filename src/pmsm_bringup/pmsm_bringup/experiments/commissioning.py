"""The commissioning of a drive, offline: identify, tune, verify on the plant, run Tests 1-3.

What the graph does with its nodes (``pmsm demo``), done here on a simulated drive in one
process and deterministic, for the drive variants the tests and the bench try (a stronger
filter, a heavier load, a lower current limit, a longer delay...): each variant either ends
with gains that settle Tests 1-3 or with a refusal that says why, never with gains that
oscillate left applied.

The pieces are the project's own: :class:`SimDrive` runs a plant (:class:`pmsm_daq_bridge.
plant.Plant` or :class:`pmsm_daq_bridge.physical.PhysicalPlant`) the way ``sim_plant`` does
sample by sample (measure, then the command answering the sample, its I/O delay, the load);
the identification is the node's (the chirp with its tail at a torque-checked amplitude, the
validation signals, :mod:`pmsm_identification.frequency`, :func:`pmsm_identification.
validation.identify`, :func:`pmsm_identification.modelio.tuner_parameters`); the tune is
:func:`pmsm_acs_tuner.tuner.tuner_from_parameters`; the verification is :func:`pmsm_acs_tuner.
commission.verify_gains` against the same drive through :class:`SimulatedPlantIO`, which
runs the controller's own per-sample handling (:class:`pmsm_controller.speed_controller.
SpeedController`); the tests run :mod:`pmsm_common.paper_tests` through the same loop.

No rclpy.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pmsm_common.drive import DRIVE, plant_load_gain
from pmsm_common.paper_tests import NORMAL_LOAD, make_experiment

from .paper_tests import experiment_metrics

__all__ = ['SimDrive', 'SimulatedPlantIO', 'identify_drive', 'commission', 'Commissioned',
           'IDENTIFICATION', 'paper_test', 'run_experiment']

IDENTIFICATION = {
    'chirp.f0': 0.2, 'chirp.duration': 3.0, 'chirp.amplitude': 0.5, 'chirp.offset': 2.5,
    'chirp.phi0': 0.0, 'chirp.tail': 0.3, 'chirp.adapt': True, 'chirp.max_limited_percent': 1.0,
    'chirp.min_amplitude': 0.1, 'torque_limit': 0.0, 'validation.signals': ['step', 'square',
                                                                           'sine'],
    'validation.duration': 0.5, 'step.initial': 2.0, 'step.final': 2.5, 'step.t_step': 0.05,
    'square.low': 2.25, 'square.high': 2.75, 'square.frequency': 2.0, 'sine.offset': 2.5,
    'sine.amplitude': 0.375, 'sine.frequency': 5.0, 'settle_time': 0.3,
}
"""The identification's settings here: the node's defaults with the demo's horizons."""


class SimDrive:
    """A simulated drive run sample by sample as ``sim_plant`` runs it (lockstep).

    Parameters
    ----------
    plant : Plant or PhysicalPlant
    load : float [N m]
        Load torque in force.
    seed, io_seed : int
        Seeds of the measurement noise and of the I/O delay's jitter.
    """

    def __init__(self, plant, load: float = NORMAL_LOAD, seed: int = 0, io_seed: int = 0):
        from pmsm_daq_bridge.io_delay import CommandDelay

        self.plant = plant
        self.load = float(load)
        self.rng = np.random.default_rng(seed)
        self.delay = (CommandDelay(plant.io, np.random.default_rng(io_seed))
                      if plant.io.active else None)
        self.x = list(plant.initial_state(1)[0])
        self.u_eff = plant.input_scalar(0.0, self.load)
        self._effort = getattr(plant, 'effort_scalar', None)

    @property
    def ts(self) -> float:
        return self.plant.ts

    def sample(self) -> tuple[float, float]:
        """The speed sample now [rad/s] and the torque [N m] (NaN: the model has none)."""
        y = self.plant.measure_scalar(self.x, self.u_eff, self.rng)
        return y, (self._effort(self.x) if self._effort is not None else math.nan)

    def command(self, u: float) -> float:
        """Apply the command answering the sample; the state one period on. Returns what
        the DAC output."""
        applied, _ = self.plant.command_scalar(u)
        if self.delay is None:
            self.u_eff = self.plant.input_scalar(applied, self.load)
            self.x = self.plant.advance_scalar(self.x, self.u_eff)
        else:
            start, switches = self.delay.period(applied)
            self.x, self.u_eff = self.plant.advance_delayed_scalar(self.x, start, switches,
                                                                   self.load)
        return applied

    def play(self, u) -> tuple[np.ndarray, np.ndarray]:
        """Each command of ``u`` answering one sample: the speeds and torques."""
        u = np.asarray(u, dtype=float)
        y = np.empty(u.size)
        e = np.empty(u.size)
        for k in range(u.size):
            y[k], e[k] = self.sample()
            self.command(float(u[k]))
        return y, e


class SimulatedPlantIO:
    """The plant and the controller of a :class:`SimDrive`, as
    :func:`pmsm_acs_tuner.commission.verify_gains` reaches them: the controller's per-sample
    handling (``SpeedController``) with the settings ``values`` (gains, mode), the drive
    carrying on from its state between runs."""

    def __init__(self, drive: SimDrive, values: dict) -> None:
        from pmsm_controller.speed_controller import SpeedController

        self.drive = drive
        self.ctl = SpeedController({**values, 'rate_hz': 1.0 / drive.ts})
        self.k = 0

    def apply(self, values: dict) -> tuple[bool, str]:
        try:
            self.ctl.configure({**self.ctl.values, **values})
        except ValueError as exc:
            return False, str(exc)
        return True, ''

    def loop(self, r, abort=None):
        """Closed loop over the references ``r`` (one per sample): ``(y, u, effort, k_end)``;
        ``abort(k, y)`` True stops it."""
        r = np.asarray(r, dtype=float)
        n = r.size
        y, u, e = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        ts = self.drive.ts
        ref = None
        for k in range(n):
            if r[k] != ref:
                ref = float(r[k])
                self.ctl.on_reference(ref)
            y[k], e[k] = self.drive.sample()
            out = self.ctl.on_sample(self.k * ts, y[k], self.k * ts)
            cmd = 0.0 if out is None else float(out)
            u[k] = self.drive.command(cmd)
            self.k += 1
            if abort is not None and abort(k, y[k]):
                return y, u, e, k + 1
        return y, u, e, n

    def run(self, plan, abort_limit: float):
        from pmsm_acs_tuner.verify import StepRecord

        r = plan.reference()
        rec = StepRecord(r.size)
        s = plan.settle_samples
        why = []

        def abort(k, yk):
            if not math.isfinite(yk) or abs(yk) > DRIVE.max_speed:
                why.append(f'speed {yk:.4g} rad/s beyond max_speed')
                return True
            if k >= s and abs(yk - r[k]) > abort_limit:
                why.append(f'diverging: |speed - reference| = {abs(yk - r[k]):.3g} rad/s, '
                           f'{k - s} samples after the step')
                return True
            return False

        y, u, e, n = self.loop(r, abort)
        rec.y[:n], rec.r[:n], rec.effort[:n] = y[:n], r[:n], e[:n]
        rec.t[:n] = np.arange(n) * self.drive.ts
        rec.u = [float(v) for v in u[:n]]
        rec.samples = n
        rec.aborted = why[0] if why else None
        return rec


def identify_drive(drive: SimDrive, settings: dict | None = None, max_delay: int = 5):
    """The identification node's experiments and fit on ``drive``: the settle at each
    signal's first value, the chirp (with its tail) at the largest amplitude of
    ``chirp.amplitude / 2^j`` that keeps the drive at its torque limit in at most
    ``chirp.max_limited_percent`` of it, the validation signals, the measured frequency
    response, the choice against it. Returns ``(summary, result, records)``; ``ValueError``
    with the figures when the limit cannot be avoided (as the node refuses)."""
    from pmsm_identification.identification_node import chirp_input, make_inputs

    from pmsm_identification import frequency, limits, modelio, validation

    vals = {**IDENTIFICATION, **(settings or {})}
    vals.setdefault('chirp.f1', min(60.0, 0.25 / drive.ts))
    ts = drive.ts
    lo, hi = DRIVE.u_min, DRIVE.u_max
    inputs = make_inputs(vals, ts, lo, hi)
    settle = max(10, int(round(vals['settle_time'] / ts)))
    amp = float(vals['chirp.amplitude'])
    tried = []
    while True:
        u = chirp_input(vals, ts, lo, hi, amplitude=amp)
        drive.play(np.full(settle, u[0]))
        y, eff = drive.play(u)
        share = limits.limited_share(eff, float(vals['torque_limit']))
        if share is None or share.percent <= vals['chirp.max_limited_percent']:
            break
        tried.append((amp, share))
        if not vals['chirp.adapt'] or 0.5 * amp < vals['chirp.min_amplitude'] - 1e-12:
            raise ValueError(limits.refusal(share, tried, vals['chirp.offset'],
                                            vals['chirp.max_limited_percent'],
                                            vals['chirp.adapt']))
        amp *= 0.5
    records = {'chirp': (u, y)}
    for name in vals['validation.signals']:
        uv = inputs[name]
        drive.play(np.full(settle, uv[0]))
        records[name] = (uv, drive.play(uv)[0])
    frf = frequency.estimate_frf(u, y, ts, (vals['chirp.f0'], vals['chirp.f1']))
    val = {k: v for k, v in records.items() if k != 'chirp'}
    res = validation.identify(u, y, ts, val, max_delay=max_delay, frf=frf)
    lim = {'chirp_amplitude': amp, 'torque_measured': share is not None,
           'tried': [{'amplitude': a, **t.as_dict()} for a, t in tried]}
    if share is not None:
        lim['chirp'] = share.as_dict()
    summ = modelio.summary(res, DRIVE.speed_per_volt, limits=lim)
    return summ, res, records


@dataclass
class Commissioned:
    """What a commissioning ended with, per target: the tune's answer (or the refusal), the
    verification, the gains in force and Tests 1-3 with them."""

    identification: dict
    targets: dict = field(default_factory=dict)
    seconds: float = 0.0

    def settled(self, target: str, max_overshoot: float = 15.0) -> bool:
        t = self.targets.get(target, {})
        tests = t.get('tests') or {}
        return bool(tests) and all(
            m['settling_time'] is not None and m['overshoot_percent'] <= max_overshoot
            for m in tests.values())


def commission(plant, targets=('pid', 'fstpid'), tuner_settings: dict | None = None,
               identification: dict | None = None, tests=(1, 2, 3),
               duration: float | None = None, t_step: float | None = None,
               previous: dict | None = None, seed: int = 0) -> Commissioned:
    """Identify ``plant``, tune each target on the result, verify on the plant, run Tests
    1-3 with the gains in force (module docstring). ``tuner_settings``: tuner parameters on
    top (``acs.*``, ``cost.*``...); ``previous``: the controller's settings before the tune
    (default its configured ones, mode off)."""
    from pmsm_acs_tuner.commission import verify_gains
    from pmsm_acs_tuner.tuner import TuneError, tuner_from_parameters
    from pmsm_controller.speed_controller import SpeedController

    from pmsm_controller import controllers
    from pmsm_identification import modelio

    t0 = time.perf_counter()
    drive = SimDrive(plant, seed=seed)
    try:
        summ, _res, _rec = identify_drive(drive, identification)
    except ValueError as exc:
        return Commissioned({'refused': str(exc)}, seconds=time.perf_counter() - t0)
    ident = {k: summ.get(k) for k in ('best', 'explanation', 'limits')}
    best = next(m for m in summ['models'] if m['name'] == summ['best'])
    ident.update(num=best['num'], den=best['den'], delay_s=best['delay_s'],
                 band=(summ.get('measurement') or {}).get('band'))
    out = Commissioned(ident)
    if not ident['band']:
        out.identification['refused'] = 'the chosen model is trusted nowhere'
        out.seconds = time.perf_counter() - t0
        return out
    base = dict(previous or {k: v for k, v in SpeedController().values.items()})
    base.setdefault('mode', 'off')
    kw = {k: v for k, v in (('duration', duration), ('t_step', t_step)) if v is not None}
    ref = float(make_experiment(1, DRIVE.speed_per_volt, **kw).reference)
    for target in targets:
        params = {**modelio.tuner_parameters(summ), 'target': target, 'loop.ts': drive.ts,
                  'loop.reference': ref, 'loop.load_time': 0.0,
                  'loop.load_torque': NORMAL_LOAD, **(tuner_settings or {})}
        # the load on the plant's path: at the command of the LTI plant, taken up by the
        # physical drive's own speed loop
        params.setdefault('loop.volts_per_newton_metre', float(plant_load_gain(
            getattr(plant, 'kind', 'lti'), best['num'], best['den'], DRIVE.speed_per_volt,
            DRIVE.motor)))
        row: dict = {}
        try:
            tuner = tuner_from_parameters(params)
            result = tuner.tune(pareto=False)
        except (TuneError, ValueError) as exc:
            row['refused'] = str(exc)
            out.targets[target] = row
            continue
        row['tune'] = {'gains': result.gains, 'cost': result.cost, 'margins': result.margins}
        io = SimulatedPlantIO(drive, base)
        ver = verify_gains(tuner, result.gains, {**base, 'mode': base['mode']}, io)
        row['verification'] = {k: ver[k] for k in ('verdict', 'reason', 'gains')}
        row['verification']['attempts'] = [
            {k: a.get(k) for k in ('a', 'passed', 'aborted')} for a in ver['attempts']]
        gains = ver['gains']
        row['gains'] = gains
        if ver['verdict'] == 'rolled_back':
            out.targets[target] = row
            continue
        row['tests'] = {}
        for n in tests:
            m = paper_test(plant, {**base, **gains, 'mode': target}, n, seed, **kw)
            row['tests'][str(n)] = {k: m[k] for k in ('settling_time', 'overshoot_percent',
                                                      'iae', 'rise_time')}
        row['kind'] = controllers.get(target).name
        out.targets[target] = row
    out.seconds = time.perf_counter() - t0
    return out


def paper_test(plant, values: dict, n: int, seed: int = 0, **kw) -> dict:
    """Test ``n`` on ``plant`` from rest, the controller at the settings ``values`` (gains,
    mode): its :func:`~pmsm_bringup.experiments.paper_tests.experiment_metrics`. ``kw``:
    :func:`~pmsm_common.paper_tests.make_experiment`'s ``duration``, ``t_step``; the drive's
    noise seeded ``seed + n``."""
    exp = make_experiment(n, DRIVE.speed_per_volt, **kw)
    loop = SimulatedPlantIO(SimDrive(plant, load=exp.segments[0][2], seed=seed + n), values)
    return experiment_metrics(exp, *run_experiment(exp, loop))


def run_experiment(exp, loop: SimulatedPlantIO) -> tuple[np.ndarray, np.ndarray]:
    """One of Tests 1-3 through the loop from rest: ``(t, speed)``; the load of each
    segment set on the drive at its start."""
    ts = loop.drive.ts
    n = int(round(exp.duration / ts))
    t = np.arange(n) * ts
    r = exp.reference_at(t)
    load = np.full(n, exp.segments[0][2])
    for t_seg, _, tl in exp.segments[1:]:
        load = np.where(t >= t_seg - 1e-12, tl, load)
    y = np.empty(n)
    start = 0
    for k in np.concatenate([np.flatnonzero(np.diff(load) != 0.0) + 1, [n]]):
        loop.drive.load = float(load[start])
        y[start:k] = loop.loop(r[start:k])[0]
        start = k
    return t, y
