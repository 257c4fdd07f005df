"""The record of the last tune: ``<ROS home>/pmsm/last_tune.json``.

Written after every tune whose gains were found, by the ``acs_tuner`` node (``~/tune``, once
the controller accepted them) and by ``pmsm tune``; never after a refused tune (no candidate
passed, or unstable gains). Read by ``pmsm experiment`` when no gains are given. Layout
(JSON; the ``gains`` key is what ``--gains-file`` reads too)::

    {"gains": {"kp", "ki", "kd"[, "ke", "kde"]},   topic units (V s/rad, V/rad, V s^2/rad)
     "cost": float, "target": "pid" | "fstpid",
     "model": {"num", "den", "order"[, "zeros", "poles", "gain"]} | null,
                 (zeros, poles as [re, im] pairs: a model given as zeros-poles-gain or
                 state space, ``ClosedLoop.model_summary``)
     "source": "acs_tuner node /pmsm/acs_tuner" | "pmsm tune", "time": ISO 8601 UTC}
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path

from pmsm_common.paths import pmsm_home

__all__ = ['last_tune_path', 'record_last_tune', 'read_last_tune']


def last_tune_path() -> Path:
    """``<ROS home>/pmsm/last_tune.json`` (ROS home: ``$ROS_HOME`` or ``~/.ros``)."""
    return pmsm_home() / 'last_tune.json'


def record_last_tune(gains: dict, cost: float, target: str, source: str,
                     model: dict | None = None, path: Path | None = None,
                     margins: dict | None = None) -> Path:
    """Write the record atomically; returns its path. Raises OSError if it cannot.

    ``margins``: the tune's discrete margins (:attr:`pmsm_acs_tuner.tuner.TuneResult.margins`),
    kept with the gains (JSON-safe, None where not finite)."""
    path = Path(path) if path is not None else last_tune_path()
    doc = {'gains': {k: float(v) for k, v in gains.items()},
           'cost': float(cost) if math.isfinite(cost) else None, 'target': target,
           'model': model, 'source': source, 'margins': margins,
           'time': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix='.last_tune.', suffix='.json')
    try:
        with os.fdopen(fd, 'w') as fh:
            json.dump(doc, fh, indent=2)
            fh.write('\n')
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_last_tune(path: Path | None = None) -> dict | None:
    """The record, or None when there is none (or it is unreadable)."""
    path = Path(path) if path is not None else last_tune_path()
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    g = doc.get('gains') if isinstance(doc, dict) else None
    if not isinstance(g, dict) or not all(k in g for k in ('kp', 'ki', 'kd')):
        return None
    return doc
