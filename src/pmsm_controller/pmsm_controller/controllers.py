"""Controller types, registered once: name, law switch, tunable gains, defaults, encoding.

Every other module takes the controller types from here: the law (its mode codes), the
controller node and the replay (the ``mode`` parameter and its choices), the tuner (its
``target``, the gains it tunes and their default ACS encoding), the CLI (``--controller``,
``--target``), the parameter files (validated against :data:`MODE_NAMES`) and the report's
variants and labels (``pmsm_bringup.experiments.variants``). No rclpy,
no numpy: importing it costs nothing.

::

    from pmsm_controller import controllers
    controllers.get('fstpid').gains        # ('kp', 'ki', 'kd', 'ke', 'kde', 'kp1_scale', ...)
    controllers.GAINS['kd'].point           # -3: the default encoding reads 0.000ddddd
    controllers.names()                     # ('pid', 'fstpid'): the types a tuner can tune
    controllers.MODE_NAMES                  # ('off', 'pid', 'fstpid'): the node's modes

Adding a type (doc/controller.md, "Adding a controller type"): its ``MODE_*`` code and its
:class:`ControllerType` entry here (with any new :class:`Gain`), its branch in
``pmsm_controller/law.py`` (``law_core`` and the numpy twin ``step_numpy``; a new gain also
gets its ``params`` column and ``pack_params`` keyword there), and its test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pmsm_common.drive import DRIVE

__all__ = ['Gain', 'ControllerType', 'GAINS', 'SETPOINT_WEIGHT', 'TUNABLE', 'TYPES', 'OFF',
           'DEFAULT', 'MODE_OFF', 'MODE_PID', 'MODE_FSTPID', 'MODES', 'MODE_NAMES', 'get',
           'names', 'default_points']

GAIN_MAX = 1.0e4

# Mode codes: the law's switch (pmsm_controller.law reads them as compile-time constants).
MODE_OFF = 0      # the law computes nothing; another node may drive the plant
MODE_PID = 1
MODE_FSTPID = 2

OFF = 'off'


@dataclass(frozen=True)
class Gain:
    """A gain of the law, tunable by the ACS tuner.

    Attributes
    ----------
    name : str
        Parameter name (node, tuner, ``pack_params`` keyword).
    default : float
        The controller node's default.
    lo, hi : float
        The node's parameter range.
    unit, description : str
    point : int
        Digits before the decimal point in the tuner's default encoding (5 digits per gain):
        0 reads ``0.ddddd``, 1 ``d.dddd``, -3 ``0.000ddddd``.
    positive : bool
        Must be > 0 (a normalizing gain), not only >= 0.
    symbol : str
        How the report's labels write it (``Kp``); '' for a refinement the labels leave
        unnamed (the fuzzy output scalings).
    """

    name: str
    default: float
    lo: float
    hi: float
    unit: str
    description: str
    point: int
    positive: bool = False
    symbol: str = ''


@dataclass(frozen=True)
class ControllerType:
    """A controller type: what ``mode: <name>`` runs.

    Attributes
    ----------
    name : str
        The mode name (node parameter ``mode``, tuner ``target``, ``--controller``).
    code : int
        The law's mode code (``opts[:, O_MODE]``).
    gains : tuple of str
        The gains the tuner tunes for this type, in encoding order (names in :data:`GAINS`).
    label : str
        Short name for reports (the report's labels of its runs and tune are made from it:
        ``pmsm_bringup.experiments.variants``).
    description : str
    fuzzy : bool
        Uses the fuzzy tables (the tuner's loop compiles the fuzzy branch only for these).
    """

    name: str
    code: int
    gains: tuple[str, ...]
    label: str
    description: str
    fuzzy: bool = False


GAINS: dict[str, Gain] = {g.name: g for g in (
    Gain('kp', 0.05, 0.0, GAIN_MAX, 'V s/rad', 'proportional gain Kp', 0, symbol='Kp'),
    Gain('ki', 1.0, 0.0, GAIN_MAX, 'V/rad', 'integral gain Ki', 1, symbol='Ki'),
    Gain('kd', 0.0, 0.0, GAIN_MAX, 'V s^2/rad', 'derivative gain Kd', -3, symbol='Kd'),
    # |e| = 2 V of speed signal (20 pi rad/s with 10 pi rad/s per V) -> E = 1
    Gain('ke', 1.0 / (2.0 * DRIVE.speed_per_volt), 1e-9, 1e6, 's/rad',
         'fuzzy error normalizing gain Ke', -1, positive=True, symbol='Ke'),
    # |de/dt| = 1000 rad/s^2 -> DE = 1
    Gain('kde', 1.0e-3, 1e-12, 1e6, 's^2/rad', 'fuzzy error-rate normalizing gain Kde', -2,
         positive=True, symbol='Kde'),
    # output scaling of the fuzzy multipliers about 1 (pmsm_controller.law): 1 = the rules
    # file's universes, 0 = the plain PID exactly
    *(Gain(f'{o}1_scale', 1.0, 0.0, 1.0, '-', f'output scaling of the fuzzy {o.upper()[:1]}'
           f'{o[1:]}1 about 1 (its universe mapped x -> 1 + s (x - 1); 1: the rules file, '
           '0: the plain PID)', 0) for o in ('kp', 'ki', 'kd')),
)}
"""Every gain of the law, in the order the node declares them."""

SETPOINT_WEIGHT = Gain('setpoint_weight', 1.0, 0.0, 1.0, '-',
                       'setpoint weight b of the proportional term (P acts on b r - y; the '
                       'feedback loop, hence its margins, does not depend on it)', 0,
                       symbol='b')
"""The law setting a tuner may tune with the gains of any type (a two-degree-of-freedom
PID): the controller node declares it among its law settings, not among :data:`GAINS`."""

TUNABLE: dict[str, Gain] = {**GAINS, SETPOINT_WEIGHT.name: SETPOINT_WEIGHT}
"""Everything a tuner may tune, by name: :data:`GAINS` and :data:`SETPOINT_WEIGHT`."""

TYPES: dict[str, ControllerType] = {t.name: t for t in (
    ControllerType('pid', MODE_PID, ('kp', 'ki', 'kd'), 'PID',
                   'discrete PID: filtered derivative, anti-windup, setpoint weights'),
    ControllerType('fstpid', MODE_FSTPID, ('kp', 'ki', 'kd', 'ke', 'kde', 'kp1_scale',
                                           'ki1_scale', 'kd1_scale'), 'FSTOPID',
                   'fuzzy self-tuned PID (eq. 7): the PID gains times fuzzy multipliers',
                   fuzzy=True),
)}
"""The controller types, by name (every mode except ``off``)."""

DEFAULT = 'pid'
"""The node's default mode and the tuner's default target."""

MODES: dict[str, int] = {OFF: MODE_OFF, **{t.name: t.code for t in TYPES.values()}}
"""Mode name -> law code, ``off`` included."""
MODE_NAMES: tuple[str, ...] = tuple(MODES)


def _check() -> None:
    codes = [t.code for t in TYPES.values()]
    if len(set(codes)) != len(codes) or MODE_OFF in codes:
        raise RuntimeError('controller types need distinct codes, none equal to MODE_OFF')
    for t in TYPES.values():
        unknown = [g for g in t.gains if g not in GAINS]
        if unknown:
            raise RuntimeError(f'controller type {t.name}: unknown gain {unknown[0]}')
    for g in GAINS.values():
        if not (math.isfinite(g.default) and g.lo <= g.default <= g.hi):
            raise RuntimeError(f'gain {g.name}: default outside its range')


_check()
if DEFAULT not in TYPES:
    raise RuntimeError(f'default controller type {DEFAULT!r} is not registered')


def names() -> tuple[str, ...]:
    """Names of the controller types (what a tuner can tune): every mode except ``off``."""
    return tuple(TYPES)


def get(name: str) -> ControllerType:
    """The type called ``name``.

    Raises
    ------
    ValueError
        Unknown name (the message lists the known ones).
    """
    try:
        return TYPES[name]
    except (KeyError, TypeError):
        raise ValueError(f'unknown controller type {name!r} (one of '
                         f'{", ".join(TYPES)})') from None


def default_points(name: str) -> tuple[int, ...]:
    """Digits before the decimal point of each tuned gain of type ``name`` (ACS encoding)."""
    return tuple(GAINS[g].point for g in get(name).gains)
