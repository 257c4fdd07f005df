"""Identification model families, registered once: name, order, meaning, default search.

A family is a transfer-function shape ``n_poles`` poles over ``n_zeros`` zeros
(:class:`pmsm_identification.nls.Structure` fits every shape with ``1 <= n_poles <= 4`` and
``n_zeros < n_poles``); a structure is a family with an input delay (``p2z1d2.3``: the family
``p2z1`` with 2.3 samples of delay, searched by default, ``nls`` module docstring). Every
other module takes the families from here: the structure names the fits accept
(:func:`pmsm_identification.nls.parse_structure`), the identification node's ``structures``
parameter (its default and check), ``pmsm identify --structures``, the identification bench
and the report's labels (:func:`describe`). No numpy: importing it costs nothing.

::

    from pmsm_identification import families
    families.DEFAULT                  # ('p1', 'p2', 'p2z1', 'p3'): what a fit tries by default
    families.get('p2z1').meaning      # 'the paper's model with a zero: ...'
    families.describe('p2z1d2.3')     # 'p2z1: 2 poles, 1 zero, input delay 2.3 samples'

Adding a family: its :class:`Family` entry here (``default=True`` to have every fit try it);
the fit, the node, the CLI, the bench and the report take it from the registry.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ['Family', 'FAMILIES', 'DEFAULT', 'get', 'names', 'split', 'describe']

_NAME_RX = re.compile(r'^(p\d(?:z\d)?)(?:d(\d+(?:\.\d+)?))?$')


@dataclass(frozen=True)
class Family:
    """A transfer-function shape the identification fits.

    Attributes
    ----------
    name : str
        ``p<poles>`` or ``p<poles>z<zeros>`` (MATLAB's ``tfest(data, np, nz)``).
    n_poles, n_zeros : int
    meaning : str
        What the shape stands for on this drive (one line, for help texts and the report).
    default : bool
        Tried by every fit that names no structures.
    """

    name: str
    n_poles: int
    n_zeros: int
    meaning: str
    default: bool = False

    def __post_init__(self) -> None:
        want = f'p{self.n_poles}' + (f'z{self.n_zeros}' if self.n_zeros else '')
        if self.name != want:
            raise ValueError(f'family {self.name!r}: its name must be {want!r}')
        if not (1 <= self.n_poles <= 4 and 0 <= self.n_zeros < self.n_poles):
            raise ValueError(f'family {self.name!r}: need 1 <= poles <= 4 and zeros < poles')


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family('p1', 1, 0, 'the closed speed loop of the drive as one lag', default=True),
    Family('p2', 2, 0, "the paper's model k / (a s^2 + b s + c) (Table 1)", default=True),
    Family('p2z1', 2, 1, "the paper's model with a zero: the current loop's lead or a "
           'filter that the two poles do not carry', default=True),
    Family('p3', 3, 0, "the paper's model with one more lag: the drive's speed or output "
           'filter', default=True),
    Family('p3z1', 3, 1, 'three poles and a zero: a filter lag and the current loop together'),
    Family('p4', 4, 0, 'four poles: both filters of the drive beside the two loop poles'),
)}
"""Every family, by name."""

DEFAULT: tuple[str, ...] = tuple(n for n, f in FAMILIES.items() if f.default)
"""The families a fit tries when it names none."""


def names() -> tuple[str, ...]:
    """Every family's name, in registration order."""
    return tuple(FAMILIES)


def get(name: str) -> Family:
    """The family ``name`` (``ValueError`` naming the known ones if there is none)."""
    try:
        return FAMILIES[name]
    except KeyError:
        raise ValueError(f'unknown model family {name!r} (one of {", ".join(FAMILIES)})') \
            from None


def split(structure: str) -> tuple[Family, float]:
    """A structure name -> (its family, its input delay [samples]); ``ValueError`` naming the
    problem when it is malformed or its family is not registered."""
    m = _NAME_RX.match(structure.strip())
    if not m:
        raise ValueError(f'unknown model structure {structure!r} (a family of '
                         f'{", ".join(FAMILIES)}, with an optional delay: p2d1, p2z1d1.5)')
    return get(m.group(1)), float(m.group(2) or 0.0)


def describe(structure: str) -> str:
    """One line for a structure name: ``p2z1: 2 poles, 1 zero, input delay 2.3 samples``
    (the name as it is when it is not a registered family's)."""
    try:
        fam, delay = split(structure)
    except ValueError:
        return structure
    parts = [f'{fam.n_poles} pole' + ('s' if fam.n_poles > 1 else '')]
    if fam.n_zeros:
        parts.append(f'{fam.n_zeros} zero' + ('s' if fam.n_zeros > 1 else ''))
    if delay:
        parts.append(f'input delay {delay:g} samples')
    return f'{fam.name}: ' + ', '.join(parts)
