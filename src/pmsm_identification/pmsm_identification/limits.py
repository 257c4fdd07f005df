"""Did the drive run into its torque (current) limit during a record?

A linear model fitted to a record in which the drive's speed controller sat at its current
limit is the model of a saturated drive: its gain and phase near the resonance are off (on
the physical drive model a 2 V chirp put 50 % of gain error at 20 Hz, with the coherence
still above 0.95, so the frequency response alone does not tell). The drive's torque is the
``effort`` of the ``speed`` JointState [N m] where the plant side measures it (the simulated
physical drive; a daq_bridge with a torque channel). :func:`limited_share` is the share of
the record's samples at the limit:

* ``limit > 0`` [N m]: samples with ``|effort| >= (1 - tol) limit``;
* ``limit = 0`` (not configured): the limit is taken as the largest ``|effort|`` of the
  record, and only the samples of flat tops count: runs of at least ``flat`` samples within
  ``tol`` of it (a drive held at its limit stays there, the peak of an unsaturated
  oscillation passes).

On the physical drive model (20 A, 8.63 N m) the demo's chirp around 2.5 V put the drive at
its limit in 11.6 % of the samples at 2 V amplitude, 4.4 % at 1 V, 0.2 % at 0.5 V (its
resonance peak just touching it) and none at 0.25 V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ['LimitShare', 'limited_share', 'refusal']


@dataclass(frozen=True)
class LimitShare:
    """How much of a record the drive spent at its torque limit.

    Attributes
    ----------
    percent : float [%]
        Share of the samples at the limit.
    limit : float [N m]
        The limit used (configured, or the record's largest ``|effort|``).
    configured : bool
        Whether the limit was given (else taken from the record).
    samples : int
        Samples with a torque reading.
    peak : float [N m]
        Largest ``|effort|`` of the record.
    """

    percent: float
    limit: float
    configured: bool
    samples: int
    peak: float

    def as_dict(self) -> dict:
        return {'percent': self.percent, 'limit_nm': self.limit, 'configured': self.configured,
                'samples': self.samples, 'peak_nm': self.peak}

    def text(self, what: str = 'the record') -> str:
        how = 'configured' if self.configured else 'the largest |torque| of the record'
        return (f'the drive was at its torque limit ({self.limit:.3g} N m, {how}) in '
                f'{self.percent:.1f} % of {what}')


def _runs(mask: np.ndarray) -> np.ndarray:
    """Length of the run of true values each sample belongs to (0 where false)."""
    out = np.zeros(mask.size, dtype=int)
    if not mask.any():
        return out
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    for a, b in zip(starts, stops, strict=True):
        out[a:b] = b - a
    return out


def limited_share(effort, limit: float = 0.0, tol: float = 0.01, flat: int = 3
                  ) -> LimitShare | None:
    """:class:`LimitShare` of a torque record ``effort`` [N m] (NaN: no reading); None when
    the record holds no reading at all (module docstring)."""
    e = np.abs(np.asarray(effort, dtype=float).ravel())
    have = np.isfinite(e)
    if not have.any():
        return None
    if not (math.isfinite(limit) and limit >= 0):
        raise ValueError(f'torque limit must be >= 0 [N m], got {limit!r}')
    e = e[have]
    peak = float(e.max())
    if limit > 0:
        at = e >= (1.0 - tol) * limit
        used, configured = float(limit), True
    else:
        near = e >= (1.0 - tol) * peak if peak > 0 else np.zeros(e.size, dtype=bool)
        at = near & (_runs(near) >= flat)
        used, configured = peak, False
    return LimitShare(percent=100.0 * float(np.count_nonzero(at)) / e.size, limit=used,
                      configured=configured, samples=int(e.size), peak=peak)


def refusal(share: LimitShare, tried: list[tuple[float, LimitShare]], offset: float,
            most: float, adapt: bool) -> str:
    """Why an identification refuses a chirp the drive spent too long at its limit in:
    ``share`` of the last try at ``tried[-1][0]`` V (``tried``: every amplitude with its
    share), around ``offset`` [V], at most ``most`` [%] allowed. More than half the chirp at
    the limit: the drive cannot hold the operating point at all."""
    amp = tried[-1][0] if tried else math.nan
    seen = '; '.join(f'{a:g} V: {s.percent:.1f} %' for a, s in tried)
    if share.percent > 50.0:
        return (f'the drive cannot hold the operating point: {share.text("the chirp")} '
                f'around {offset:g} V even at {amp:g} V of amplitude (tried {seen}): it needs '
                'more torque than its limit there under this load; lower chirp.offset or the '
                'load')
    return (f'{share.text("the chirp")} at {amp:g} V (tried {seen}; at most {most:g} % '
            'allowed): a model fitted to it would be that of a saturated drive; lower '
            'chirp.amplitude' + ('' if adapt else ' or set chirp.adapt'))
