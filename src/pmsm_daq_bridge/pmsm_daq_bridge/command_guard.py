"""Input guard shared by the plant-side nodes: validation, clamp and watchdog of commands.

For each command ``u`` [V] received at time ``t`` [s]::

    u not finite              -> rejected, counted; the last valid command is held
    u < u_min or u > u_max    -> clamped to [u_min, u_max], counted
    otherwise                 -> accepted

and the voltage to apply at time ``t``::

    u_out(t) = u_last                   if t - t_last <= command_timeout
             = clip(0, u_min, u_max)    otherwise (no command yet, or commands stopped)

A 'stale' event is reported once when the gap first exceeds the timeout (also when no command
came at all within the timeout after :meth:`reset`), 'resumed' when commands return.

While the guard is *blocked* (:meth:`block`: a publisher that may not command the plant is on
the topic, :mod:`pmsm_common.exclusive`) the output is the safe voltage whatever arrives; on
:meth:`unblock` the last command is forgotten (it may have been the foreign one) and the output
stays safe until a new command arrives.

The time base is the caller's: wall time for a real-time loop, sample time for lockstep (so the
watchdog is deterministic there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ['CommandGuard', 'GuardCounters']

ACCEPTED, CLAMPED, REJECTED = 'accepted', 'clamped', 'rejected'


@dataclass
class GuardCounters:
    """Event counts since start (not cleared by :meth:`CommandGuard.reset`)."""

    accepted: int = 0
    clamped: int = 0
    rejected: int = 0
    stale_events: int = 0
    blocked_events: int = 0


class CommandGuard:
    """Validate, clamp and time out drive commands.

    Parameters
    ----------
    u_min, u_max : float [V]
        Output range of the actuator, ``u_min < u_max``.
    command_timeout : float > 0 [s]
        Longest gap between valid commands before the output goes to the safe voltage.
    """

    def __init__(self, u_min: float, u_max: float, command_timeout: float) -> None:
        if not (math.isfinite(u_min) and math.isfinite(u_max) and u_max > u_min):
            raise ValueError(f'need finite u_min < u_max, got [{u_min}, {u_max}]')
        if not (math.isfinite(command_timeout) and command_timeout > 0):
            raise ValueError(f'command_timeout must be > 0, got {command_timeout!r}')
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.command_timeout = float(command_timeout)
        self.safe = min(max(0.0, self.u_min), self.u_max)
        self.counters = GuardCounters()
        self.blocked: str | None = None
        self.reset(None)

    def block(self, reason: str) -> None:
        """Output the safe voltage until :meth:`unblock` (``reason`` for the status)."""
        if self.blocked is None:
            self.counters.blocked_events += 1
        self.blocked = str(reason)

    def unblock(self, t: float) -> None:
        """End a block at ``t`` [s]: the last command is dropped, a new one is needed (the
        timeout counts from ``t``)."""
        if self.blocked is None:
            return
        self.blocked = None
        was_stale = self.stale
        self.reset(t)
        # a block that began or ended in the watchdog's 0 V stays stale until a command comes:
        # its return is then 'resumed', as after any stale period
        self.stale = was_stale

    def reset(self, t: float | None) -> None:
        """Forget the last command: output the safe voltage until a new command arrives; the
        timeout counts from ``t`` [s] (None: only a command starts it)."""
        self.last: float = self.safe
        self.last_time: float | None = None
        self.since: float | None = None if t is None else float(t)
        self.stale: bool = False

    def submit(self, u: float, t: float) -> str:
        """Take command ``u`` [V] received at ``t`` [s]; returns accepted|clamped|rejected."""
        u = float(u)
        if not math.isfinite(u):
            self.counters.rejected += 1
            return REJECTED
        self.last_time = float(t)
        if u < self.u_min or u > self.u_max:
            self.last = min(max(u, self.u_min), self.u_max)
            self.counters.clamped += 1
            return CLAMPED
        self.last = u
        self.counters.accepted += 1
        return ACCEPTED

    def output(self, t: float) -> tuple[float, str | None]:
        """Voltage to apply at ``t`` [s] and the watchdog transition, if any.

        Returns
        -------
        u : float [V]
        event : 'stale', 'resumed' or None
            'stale' when the output just fell back to the safe voltage, 'resumed' when valid
            commands came back.
        """
        ref = self.last_time if self.last_time is not None else self.since
        stale = ref is not None and (t - ref) > self.command_timeout
        if self.stale and self.last_time is None:
            stale = True        # stale, and no command since an unblock: still waiting
        event = None
        if stale and not self.stale:
            self.counters.stale_events += 1
            event = 'stale'
        elif not stale and self.stale:
            event = 'resumed'
        self.stale = stale
        if self.blocked is not None:
            return self.safe, event
        return (self.safe if stale or self.last_time is None else self.last), event

    def touch(self, t: float) -> None:
        """Restart the timeout at ``t`` without a new command (e.g. after a pause)."""
        if self.last_time is not None:
            self.last_time = float(t)
        else:
            self.since = float(t)
