"""Rule base of the fuzzy self-tuner: load, validate and pack a rules YAML file.

File format (see ``pmsm_controller/data/fstpid_rules.yaml``, the default)::

    source: <where the tables come from>
    input_labels: [NB, NM, NS, ZE, PS, PM, PB]      # optional, must be these 7 if present
    output_labels: [Z, MS, S, M, B, MB, VB]         # optional, must be these 7 if present
    universe: {kp1: [lo, hi], ki1: [lo, hi], kd1: [lo, hi]}   # finite, 0 <= lo < hi
    rules:
      kp1: 7 rows (E = NB..PB) of 7 labels (DE = NB..PB)
      ki1: ...
      kd1: ...

A malformed file raises :class:`RulesError` naming the table, the row and the column at fault
(1-based, with the input labels), e.g. ``rules.kd1 row 3 (E=NS) column 5 (DE=PS): unknown
label 'XL'``.
"""

from __future__ import annotations

import importlib.resources
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from pmsm_controller.fuzzy import NSETS, uniform_sets

__all__ = ['INPUT_LABELS', 'OUTPUT_LABELS', 'OUTPUTS', 'FuzzyTables', 'RulesError',
           'default_rules_path', 'load_rules', 'tables_from_dict']

INPUT_LABELS = ('NB', 'NM', 'NS', 'ZE', 'PS', 'PM', 'PB')
OUTPUT_LABELS = ('Z', 'MS', 'S', 'M', 'B', 'MB', 'VB')
OUTPUTS = ('kp1', 'ki1', 'kd1')


class RulesError(ValueError):
    """A rules file that cannot be used; the message names the place at fault."""


@dataclass(frozen=True)
class FuzzyTables:
    """Packed rule base for the kernels (shared by the whole batch).

    Attributes
    ----------
    in_mf : ndarray (2, 7, 3)
        Input set corners on [-1, 1] (E, DE).
    out_mf : ndarray (3, 7, 3)
        Output set corners of kp1, ki1, kd1 on their universes.
    rules : ndarray (3, 7, 7) int64
        Output set index for (E set, DE set).
    universe : ndarray (3, 2)
        ``[lo, hi]`` of kp1, ki1, kd1.
    source : str
        Where the tables come from.
    path : str
        The file they were read from ('' when built from a dict).
    """

    in_mf: np.ndarray
    out_mf: np.ndarray
    rules: np.ndarray
    universe: np.ndarray
    source: str
    path: str = ''


def default_rules_path() -> Path:
    """Path of the packaged default rule base ``data/fstpid_rules.yaml``."""
    return Path(str(importlib.resources.files('pmsm_controller') / 'data' / 'fstpid_rules.yaml'))


def _universe(doc: dict, name: str) -> tuple[float, float]:
    uni = doc.get('universe')
    if not isinstance(uni, dict) or name not in uni:
        raise RulesError(f'universe.{name}: missing (need [lo, hi])')
    v = uni[name]
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise RulesError(f'universe.{name}: need a list [lo, hi], got {v!r}')
    try:
        lo, hi = float(v[0]), float(v[1])
    except (TypeError, ValueError):
        raise RulesError(f'universe.{name}: not numbers: {v!r}') from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0.0 or not lo < hi:
        raise RulesError(f'universe.{name}: bad universe [{lo}, {hi}]: need finite '
                         f'0 <= lo < hi (a gain multiplier)')
    return lo, hi


def _labels(doc: dict, key: str, expected: tuple[str, ...]) -> None:
    if key not in doc:
        return
    v = doc[key]
    if not isinstance(v, (list, tuple)) or tuple(str(x) for x in v) != expected:
        raise RulesError(f'{key}: must be {list(expected)}, got {v!r}')


def tables_from_dict(doc: dict, path: str = '') -> FuzzyTables:
    """Validate a parsed rules document and pack it (see the module docstring)."""
    if not isinstance(doc, dict):
        raise RulesError('rules file: top level must be a mapping')
    _labels(doc, 'input_labels', INPUT_LABELS)
    _labels(doc, 'output_labels', OUTPUT_LABELS)
    tables = doc.get('rules')
    if not isinstance(tables, dict):
        raise RulesError('rules: missing mapping with kp1, ki1, kd1')
    index = {lab: k for k, lab in enumerate(OUTPUT_LABELS)}
    rules = np.zeros((len(OUTPUTS), NSETS, NSETS), dtype=np.int64)
    universe = np.zeros((len(OUTPUTS), 2))
    for o, name in enumerate(OUTPUTS):
        universe[o] = _universe(doc, name)
    for o, name in enumerate(OUTPUTS):
        t = tables.get(name)
        if not isinstance(t, list):
            raise RulesError(f'rules.{name}: missing 7x7 table')
        if len(t) != NSETS:
            raise RulesError(f'rules.{name}: wrong shape: {len(t)} rows, need {NSETS}')
        for i, row in enumerate(t):
            if not isinstance(row, list) or len(row) != NSETS:
                n = len(row) if isinstance(row, list) else 'not a list'
                raise RulesError(f'rules.{name} row {i + 1} (E={INPUT_LABELS[i]}): wrong '
                                 f'shape: {n} columns, need {NSETS}')
            for j, lab in enumerate(row):
                if str(lab) not in index:
                    raise RulesError(
                        f'rules.{name} row {i + 1} (E={INPUT_LABELS[i]}) column {j + 1} '
                        f'(DE={INPUT_LABELS[j]}): unknown label {lab!r} '
                        f'(need one of {" ".join(OUTPUT_LABELS)})')
                rules[o, i, j] = index[str(lab)]
    in_mf = np.stack([uniform_sets(-1.0, 1.0), uniform_sets(-1.0, 1.0)])
    out_mf = np.stack([uniform_sets(lo, hi) for lo, hi in universe])
    return FuzzyTables(np.ascontiguousarray(in_mf), np.ascontiguousarray(out_mf),
                       np.ascontiguousarray(rules), universe, str(doc.get('source', '')), path)


def load_rules(path: str | Path | None = None) -> FuzzyTables:
    """Read and validate a rules YAML file (the packaged default when ``path`` is None).

    Raises
    ------
    RulesError
        Unreadable file, YAML error, wrong shape, unknown label or bad universe; the message
        names the place at fault.
    """
    p = Path(path) if path else default_rules_path()
    try:
        text = p.read_text(encoding='utf-8')
    except OSError as exc:
        raise RulesError(f'{p}: cannot read: {exc.strerror or exc}') from None
    except UnicodeDecodeError as exc:
        raise RulesError(f'{p}: not a UTF-8 text file (byte {exc.start})') from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RulesError(f'{p}: not valid YAML: {exc}') from None
    try:
        return tables_from_dict(doc, str(p))
    except RulesError as exc:
        raise RulesError(f'{p}: {exc}') from None
