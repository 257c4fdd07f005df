"""Modules imported at their first use, not at ``import``: scipy's large subpackages.

``import scipy.signal`` costs about 1.3 s of CPU (it pulls in ``scipy.stats``), more than
the rest of a node's start together; most workspace modules import it at the top for a call
or two made long after the node is up (identification's fit, the plant's discretization).
:func:`defer` puts a stand-in module in ``sys.modules`` for each name: ``import scipy.signal``
binds it at no cost, and the first attribute read through it (``scipy.signal.lfilter``,
``from scipy.signal import lfilter``) imports the real module, which from then on is the one
in ``sys.modules`` and on its parent package. Concurrent first uses are serialized by the
import system's own per-module lock. ``pmsm_common`` defers :data:`DEFERRED` when it is first
imported, so every workspace process starts without them.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types

__all__ = ['DEFERRED', 'defer', 'is_deferred']

DEFERRED = ('scipy.signal', 'scipy.optimize', 'scipy.linalg')
"""The modules ``pmsm_common`` defers (imported at module level, used inside functions)."""


class _Deferred(types.ModuleType):
    """Stands for a module until an attribute is read through it; then forwards to it."""

    def __getattr__(self, attr: str):
        # only reached for attributes the stand-in does not have (its spec, name and path
        # are its own): import the real module and read the attribute there
        return getattr(_real(self), attr)

    def __dir__(self):
        return dir(_real(self))

    def __repr__(self) -> str:
        return f'<deferred module {self.__name__!r}>'


def _real(stand_in: _Deferred) -> types.ModuleType:
    real = stand_in.__dict__.get('_pmsm_real')
    if real is None:
        name = stand_in.__name__
        if sys.modules.get(name) is stand_in:
            sys.modules.pop(name, None)
        real = importlib.import_module(name)
        stand_in.__dict__['_pmsm_real'] = real
    return real


def defer(*names: str) -> None:
    """Defer the import of each module in ``names`` (one already imported, or that cannot be
    found, is left as it is)."""
    for name in names:
        if name in sys.modules:
            continue
        try:
            spec = importlib.util.find_spec(name)   # imports the parent package only
        except (ImportError, ValueError):
            continue
        if spec is None or name in sys.modules:
            continue
        stand_in = _Deferred(name)
        stand_in.__spec__ = spec
        stand_in.__loader__ = spec.loader
        stand_in.__package__ = name if spec.submodule_search_locations is not None \
            else name.rpartition('.')[0]
        if spec.origin:
            stand_in.__file__ = spec.origin
        if spec.submodule_search_locations is not None:
            stand_in.__path__ = list(spec.submodule_search_locations)
        sys.modules[name] = stand_in
        parent, _, child = name.rpartition('.')
        if parent in sys.modules:
            # ``import a.b`` then ``a.b.x`` reads ``b`` on the package: the stand-in until the
            # real module's import puts itself there
            setattr(sys.modules[parent], child, stand_in)


def is_deferred(name: str) -> bool:
    """True while ``name`` is a stand-in that has not imported its module yet."""
    m = sys.modules.get(name)
    return isinstance(m, _Deferred) and '_pmsm_real' not in m.__dict__
