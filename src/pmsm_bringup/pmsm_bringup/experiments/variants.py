"""The controller variants a run tests and the report shows, made from the controller registry
(:mod:`pmsm_controller.controllers`; no rclpy, no numpy).

A run tunes the base type (:data:`BASE`, the registry's default, the PID) and may tune every
other type; its tune of type ``T`` is ``tune_<T>.json``. Each test then runs, as the experiment
``test<N>_<variant>``:

* ``BASE`` with its own tune's gains, labelled ``ACS-<label>`` (``ACS-PID``);
* for every other type ``T``: ``T`` with the base tune's gains and ``T``'s defaults for the
  gains of its own (``fstpid``, ``FSTOPID (default Ke, Kde)``), and ``T`` with its own tune's
  gains (``fstpid_acs``, ``FSTOPID (ACS-tuned Ke, Kde)``); a type with no gain of its own
  beyond the base type's reads ``(default)`` and ``(ACS-tuned)``.

Labels name a type's gains by their :attr:`~pmsm_controller.controllers.Gain.symbol` (a gain
without one is left unnamed). A type added to the registry reaches the report with no edit
here.
"""

from __future__ import annotations

from dataclasses import dataclass

from pmsm_controller import controllers

__all__ = ['BASE', 'Variant', 'VARIANTS', 'LABELS', 'tune_types', 'tune_label', 'tuned_variant',
           'others']

BASE = controllers.DEFAULT
"""The type the others are compared with (its tune gives every untuned variant its gains)."""


@dataclass(frozen=True)
class Variant:
    """A controller variant of the tests.

    Attributes
    ----------
    name : str
        The experiment's suffix (``test<N>_<name>``).
    controller : str
        The controller type it runs (the node's ``mode``).
    tune : str
        The type whose tune's gains it runs (``tune_<tune>.json``); gains of ``controller``
        that tune does not hold stay at their defaults.
    label : str
        Its name in the report's tables and figures.
    """

    name: str
    controller: str
    tune: str
    label: str


def _symbols(names) -> list[str]:
    return [controllers.GAINS[g].symbol for g in names if controllers.GAINS[g].symbol]


def tune_types() -> tuple[str, ...]:
    """The types a run may tune, :data:`BASE` first."""
    return (BASE, *(t for t in controllers.names() if t != BASE))


def tune_label(name: str) -> str:
    """The report's name of the tune of type ``name``: ``ACS-PID (Kp, Ki, Kd)``."""
    t = controllers.get(name)
    return f'ACS-{t.label} ({", ".join(_symbols(t.gains))})'


def _variants() -> dict[str, Variant]:
    base = controllers.get(BASE)
    out = [Variant(BASE, BASE, BASE, f'ACS-{base.label}')]
    for name in tune_types()[1:]:
        t = controllers.get(name)
        own = ', '.join(_symbols(g for g in t.gains if g not in base.gains))
        out += [Variant(name, name, BASE, f'{t.label} (default {own})'.replace(' )', ')')),
                Variant(f'{name}_acs', name, name,
                        f'{t.label} (ACS-tuned {own})'.replace(' )', ')'))]
    return {v.name: v for v in out}


VARIANTS: dict[str, Variant] = _variants()
"""Every variant by name, in the report's order."""
LABELS: dict[str, str] = {v.name: v.label for v in VARIANTS.values()}


def tuned_variant(name: str) -> Variant:
    """The variant that runs the tune of type ``name`` (``pid`` -> ``pid``, ``fstpid`` ->
    ``fstpid_acs``)."""
    return next(v for v in VARIANTS.values() if v.controller == name and v.tune == name)


def others() -> tuple[Variant, ...]:
    """Every variant but the base one: what the report compares with the base."""
    return tuple(v for v in VARIANTS.values() if v.name != BASE)
