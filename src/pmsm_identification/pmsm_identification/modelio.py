"""Identification results as plain data: a JSON-able summary and the model YAML file.

Units: the models are fitted on the wire's units, command [V] to speed [rad/s], so ``num`` is
in rad/s per V ("topic units"). The paper's Table 1 maps command volts to the drive's
speed-output volts; with ``speed_per_volt`` [rad/s per V] (default the drive profile's,
``pmsm_common.drive.DRIVE``: 10 pi) its numerator is
``num / speed_per_volt`` and the denominator is the same.

The model YAML (``save_model``)::

    model:                 # the chosen model, what the tuner and the plant use
      name: p2
      num: [...]           # rad/s per V, descending powers of s
      den: [1.0, ...]      # monic
      delay_samples: 0     # input delay [samples of ts], whole or fractional
      delay_s: 0.0         # the same in seconds
      ts: 0.001            # s, sample period of the data it was fitted on
      units: rad/s per V
      paper: {num: [...], den: [...], units: V/V}
    speed_per_volt: 31.4159...
    best: p2
    explanation: ...
    models: [...]          # every candidate, as in ``summary``
    measurement:           # the measured frequency response and what it says of the model
      frf: {w, re, im, coherence, n_avg, ts, method, band}     # pmsm_identification.frequency
      band: [w_lo, w_hi]   # rad/s, where the chosen model is trusted (None: nowhere)
      error_bound: [...]   # per frf.w, the model's multiplicative error bound
      implied_delay_s: ... # the delay the measurement implies for the delay-free model
      region: [...]        # bool per frf.w: the crossover region the choice weighed
    limits: {...}          # the drive at its torque limit during the chirp (when measured)

:func:`tuner_parameters` gives the tuner's ``model.*`` parameters of a summary (the model,
its delay and the measurement) and :func:`measurement` the frequency response back.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import yaml
from pmsm_common.drive import DRIVE
from pmsm_common.paths import pmsm_home

from .lti import validate_tf
from .validation import IdentificationResult

__all__ = ['MODEL_FILE', 'FIGURE_DIR', 'summary', 'save_model', 'load_model',
           'default_output_dir', 'output_paths', 'tuner_parameters', 'measurement',
           'load_summary']

MODEL_FILE = 'pmsm_model.yaml'
FIGURE_DIR = 'identification_figures'


def _fl(a) -> list[float]:
    return [float(v) for v in np.atleast_1d(np.asarray(a, dtype=float))]


def summary(result: IdentificationResult, speed_per_volt: float = DRIVE.speed_per_volt,
            units: str = 'rad/s per V', limits: dict | None = None) -> dict:
    """JSON-able summary of every candidate and the choice.

    Parameters
    ----------
    result : IdentificationResult
        Fitted on command [V] -> speed [rad/s].
    speed_per_volt : float > 0 [rad/s per V]
    limits : dict, optional
        The torque-limit check of the experiments (the identification node's), kept as is.
    """
    if not (math.isfinite(speed_per_volt) and speed_per_volt > 0):
        raise ValueError(f'speed_per_volt must be positive, got {speed_per_volt!r}')
    models = []
    for m in result.models:
        sc = result.scores.get(m.name, {})
        models.append({
            'name': m.name,
            'poles_count': m.structure.n_poles,
            'zeros_count': m.structure.n_zeros,
            'delay_samples': m.delay,
            'delay_s': float(m.delay_s),
            'num': _fl(m.num),
            'den': _fl(m.den),
            'num_std': _fl(m.num_std),
            'den_std': _fl(m.den_std),
            'units': units,
            'paper': {
                'num': _fl(m.num / speed_per_volt),
                'den': _fl(m.den),
                'num_std': _fl(m.num_std / speed_per_volt),
                'den_std': _fl(m.den_std),
                'units': 'V/V (speed volts per command volt)',
            },
            'poles': [[float(p.real), float(p.imag)] for p in m.poles()],
            'estimation_fit_percent': float(m.fit_percent),
            'fit_percent': {k: float(v.fit_percent) for k, v in sc.items()},
            'sae': {k: float(v.sae) for k, v in sc.items()},
            'mean_fit_percent': float(result.mean_fit(m.name)) if sc else None,
        })
        if m.name in result.checks:
            models[-1]['frequency_check'] = result.checks[m.name].as_dict()
    out = {
        'best': result.best,
        'explanation': result.explanation,
        'ts': float(result.ts),
        'speed_per_volt': float(speed_per_volt),
        'models': models,
    }
    if result.frf is not None:
        t = result.trust
        out['measurement'] = {
            'frf': result.frf.to_dict(),
            'band': t.get('band'),
            'coherence_band': t.get('coherence_band'),
            'error_bound': _fl(np.minimum(t['error_bound'], 1e6)),
            'relative_error': _fl(np.minimum(t['relative_error'], 1e6)),
            'implied_delay_s': float(t['implied_delay_s']),
            'region': [bool(v) for v in result.region],
        }
    if limits:
        out['limits'] = limits
    return out


def tuner_parameters(summ: dict) -> dict:
    """The tuner's ``model.*`` parameters for a summary: the chosen model [rad/s per V], its
    delay [s], period and, when measured and trusted somewhere, the frequency response, the
    trusted band and the error bound (``pmsm_acs_tuner.robust``)."""
    best = next(m for m in summ['models'] if m['name'] == summ['best'])
    out = {'model.num': _fl(best['num']), 'model.den': _fl(best['den']),
           'model.delay': float(best.get('delay_s', best.get('delay_samples', 0) * summ['ts'])),
           'model.ts': float(summ['ts'])}
    meas = summ.get('measurement')
    if meas and meas.get('band'):
        f = meas['frf']
        out.update({'model.frf.w': _fl(f['w']), 'model.frf.re': _fl(f['re']),
                    'model.frf.im': _fl(f['im']), 'model.frf.coherence': _fl(f['coherence']),
                    'model.band': _fl(meas['band']),
                    'model.error_bound': _fl(meas['error_bound'])})
    else:
        out.update({k: [0.0] for k in ('model.frf.w', 'model.frf.re', 'model.frf.im',
                                       'model.frf.coherence', 'model.band',
                                       'model.error_bound')})
    return out


def measurement(summ: dict):
    """The :class:`pmsm_identification.frequency.FrequencyResponse` of a summary or model
    file (None when it has none)."""
    from .frequency import FrequencyResponse

    meas = summ.get('measurement') if isinstance(summ, dict) else None
    if not meas or 'frf' not in meas:
        return None
    return FrequencyResponse.from_dict(meas['frf'])


def load_summary(path: str | os.PathLike) -> dict:
    """The whole model YAML (the summary ``save_model`` wrote); ``ValueError`` as
    :func:`load_model`."""
    load_model(path)
    return yaml.safe_load(Path(path).read_text(encoding='utf-8'))


def save_model(path: str | os.PathLike, summ: dict) -> Path:
    """Write the model YAML atomically (a failed write leaves the previous file intact)."""
    path = Path(path)
    best = next(m for m in summ['models'] if m['name'] == summ['best'])
    doc = {
        'model': {
            'name': best['name'],
            'num': best['num'],
            'den': best['den'],
            'delay_samples': best['delay_samples'],
            'delay_s': best.get('delay_s', best['delay_samples'] * summ['ts']),
            'ts': summ['ts'],
            'units': best['units'],
            'paper': {'num': best['paper']['num'], 'den': best['paper']['den'],
                      'units': best['paper']['units']},
        },
        **summ,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'w') as fh:
            yaml.safe_dump(doc, fh, sort_keys=False, default_flow_style=None, width=99)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_model(path: str | os.PathLike) -> dict:
    """Read the ``model`` section of a model YAML: ``{name, num, den, delay_samples, ts, ...}``.

    ``num``, ``den`` become lists of float, ``delay_samples`` a number >= 0 (0 when absent;
    an int when whole), ``ts`` [s] a positive float when present: the delay is
    ``delay_samples * ts`` seconds.

    Raises
    ------
    ValueError
        Missing file, not YAML, or no valid ``model`` section.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as e:
        raise ValueError(f'cannot read model file {path}: {e.strerror}') from None
    except UnicodeDecodeError as e:
        raise ValueError(f'model file {path} is not UTF-8 text (byte {e.start})') from None
    except yaml.YAMLError as e:
        raise ValueError(f'model file {path} is not valid YAML: {e}') from None
    m = doc.get('model') if isinstance(doc, dict) else None
    if not isinstance(m, dict) or 'num' not in m or 'den' not in m:
        raise ValueError(f'model file {path} has no model section with num and den')
    m = dict(m)
    for key in ('num', 'den'):
        v = m[key]
        if not isinstance(v, (list, tuple, int, float)) or isinstance(v, bool):
            raise ValueError(f'model file {path}: model.{key} must be a list of numbers, '
                             f'got {v!r}')
        try:
            m[key] = _fl(v)
        except (TypeError, ValueError):
            raise ValueError(f'model file {path}: model.{key} is not a list of numbers: '
                             f'{v!r}') from None
    try:
        validate_tf(m['num'], m['den'])
    except ValueError as e:
        raise ValueError(f'model file {path}: {e}') from None
    d = m.get('delay_samples', 0)
    if isinstance(d, float) and d.is_integer():
        d = int(d)
    if isinstance(d, bool) or not isinstance(d, (int, float)) or not (
            math.isfinite(d) and d >= 0):
        raise ValueError(f'model file {path}: model.delay_samples must be a number >= 0, '
                         f'got {d!r}')
    m['delay_samples'] = d
    if 'ts' in m:
        ts = m['ts']
        if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not (
                math.isfinite(ts) and ts > 0):
            raise ValueError(f'model file {path}: model.ts must be a positive period [s], '
                             f'got {ts!r}')
        m['ts'] = float(ts)
    return m


def default_output_dir() -> Path:
    """Where the identification writes when no path is given:
    ``<ROS home>/pmsm/identification`` (:func:`pmsm_common.paths.pmsm_home`)."""
    return pmsm_home() / 'identification'


def output_paths(model_path: str = '', figure_dir: str = '') -> tuple[Path, Path]:
    """The model YAML and the figure folder the identification writes.

    ``model_path`` empty: ``<default_output_dir>/pmsm_model.yaml``; ``figure_dir`` empty: the
    folder ``identification_figures`` beside the model. A relative path is taken under
    :func:`default_output_dir`, never under the current directory (which may be a source
    tree); ``~`` is expanded.
    """
    base = default_output_dir()
    model = Path(model_path).expanduser() if model_path else Path(MODEL_FILE)
    if not model.is_absolute():
        model = base / model
    figs = Path(figure_dir).expanduser() if figure_dir else model.parent / FIGURE_DIR
    if not figs.is_absolute():
        figs = base / figs
    return model, figs
