"""One commander at a time: who may publish a topic, and the foreign publishers (no rclpy).

The plant side (``sim_plant``, ``daq_bridge``) names the nodes that may command it on
``voltage_command`` (parameter ``commanders``); the controller names the nodes that may publish
``speed`` (parameter ``plants``). A node polls the graph's publishers of the topic
(``rclpy.node.Node.get_publishers_info_by_topic``: node name, namespace and the endpoint's GID)
and feeds them to an :class:`ExclusiveTopic`; any publisher of another node is foreign, and
while one is present the node is in conflict: the plant applies 0 V, the controller goes
stale. The conflict is said once when it starts (which node, on which host and process) and
once when it ends.

Names are fully qualified (``/pmsm/fstpid_controller``); a relative name in the list is taken
in the node's own namespace. A node's own publishers are never foreign. Fast DDS GIDs carry
the GUID prefix of the publisher's participant: bytes 2-3 are a host id (derived from the
host's addresses), bytes 4-5 the low 16 bits of the process id (little-endian; checked against
real processes in test/test_commander_graph.py), which is what :func:`describe` prints.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from pmsm_common.params import Param

__all__ = ['Endpoint', 'ExclusiveTopic', 'qualify', 'describe', 'commanders_param',
           'plants_param']


UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
"""The node name rmw gives an endpoint whose participant has not told its nodes (yet)."""


def commanders_param() -> Param:
    """The plant side's ``commanders``: the nodes that may publish ``voltage_command``."""
    return Param('commanders', [''], 'nodes that may publish voltage_command (relative names in '
                 "this namespace); any other publisher -> 0 V until it is gone; [''] = no check",
                 read_only=True)


def plants_param() -> Param:
    """The controller's ``plants``: the nodes that may publish ``speed``."""
    return Param('plants', [''], 'nodes that may publish speed (relative names in this '
                 "namespace); any other publisher -> stale (0 V) until it is gone; [''] = no "
                 'check', read_only=True)


def qualify(name: str, namespace: str) -> str:
    """``name`` in ``namespace`` unless it is absolute (``/``-prefixed)."""
    if name.startswith('/'):
        return name
    ns = namespace.rstrip('/')
    return f'{ns}/{name}' if ns else f'/{name}'


@dataclass(frozen=True)
class Endpoint:
    """A publisher of the watched topic: its node (fully qualified) and its GID bytes."""

    node: str
    gid: bytes = b''

    @property
    def host_id(self) -> str:
        return self.gid[2:4].hex() if len(self.gid) >= 8 else '?'

    @property
    def participant(self) -> bytes:
        """The GUID prefix (12 bytes) of the endpoint's participant: one per process and
        context."""
        return self.gid[:12] if len(self.gid) >= 12 else self.gid

    @property
    def unknown(self) -> bool:
        """The node of this endpoint is not known (yet)."""
        return UNKNOWN_NODE in self.node

    @property
    def pid(self) -> int | None:
        return int.from_bytes(self.gid[4:6], 'little') if len(self.gid) >= 8 else None


def pid16_alive(pid16: int) -> bool:
    """Whether a live process of this machine (not a zombie: a killed process its parent has
    not reaped yet) has a pid whose low 16 bits are ``pid16``."""
    try:
        pids = [int(d) for d in os.listdir('/proc') if d.isdigit()]
    except OSError:
        return True
    for pid in pids:
        if pid & 0xFFFF != pid16:
            continue
        try:
            with open(f'/proc/{pid}/stat', 'rb') as f:
                state = f.read().rsplit(b')', 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if state not in (b'Z', b'X'):
            return True
    return False


def describe(ep: Endpoint) -> str:
    """``/x/rogue (host 1a2b, pid 4242)``."""
    pid = ep.pid
    return f'{ep.node} (host {ep.host_id}, pid {pid if pid is not None else "?"})'


class ExclusiveTopic:
    """The publishers a topic may have, and whether others are present.

    Parameters
    ----------
    topic : str
        For the messages.
    allowed : iterable of str
        Node names that may publish (relative ones in ``namespace``). Empty: no check (every
        publisher is accepted).
    own : str
        This node's fully qualified name (its own publishers are never foreign).
    namespace : str
    """

    def __init__(self, topic: str, allowed: Iterable[str], own: str, namespace: str = '/',
                 host_id: str | None = None,
                 alive: Callable[[int], bool] = pid16_alive) -> None:
        self.topic = topic
        self.host_id = host_id    # this machine's, when known (else every host is "other")
        self._alive = alive
        self.allowed = frozenset(qualify(a, namespace) for a in allowed if a)
        self.own = own
        self.foreign: tuple[Endpoint, ...] = ()
        self.named = False      # a foreign node is known by name
        self.conflicts = 0      # how many times a conflict with a named node began

    @property
    def enabled(self) -> bool:
        return bool(self.allowed)

    @property
    def conflict(self) -> bool:
        return bool(self.foreign)

    def update(self, publishers: Iterable[Endpoint]) -> str | None:
        """Take the topic's publishers now; returns a line to log when the conflict begins,
        changes or ends, else None (:attr:`named`: whether a foreign node is named in it).

        A publisher whose node is not known yet (discovery gives the endpoint before its
        node's name: ``_NODE_NAME_UNKNOWN_`` for a moment, or for good when the publisher is
        no ROS node at all) counts as foreign until it is known."""
        if not self.enabled:
            return None
        eps = list(publishers)
        foreign = tuple(sorted({p for p in eps if p.node not in self.allowed
                                and p.node != self.own} | self._twins(eps),
                               key=lambda e: (e.node, e.gid)))
        was, was_named = self.foreign, self.named
        self.foreign = foreign
        named = tuple(e for e in foreign if not e.unknown)
        self.named = bool(named)
        if named and not was_named:
            self.conflicts += 1
            twins = [e for e in named if e.node in self.allowed]
            if twins:
                return (f'conflict on {self.topic}: foreign publisher '
                        f'{", ".join(describe(e) for e in named)} (more than one process '
                        f'publishes as {twins[0].node}: a second graph with the same names on '
                        'this domain)')
            return (f'conflict on {self.topic}: foreign publisher '
                    f'{", ".join(describe(e) for e in named)}; allowed: '
                    f'{", ".join(sorted(self.allowed))}')
        if named and {e.node for e in named} != {e.node for e in was if not e.unknown}:
            return (f'conflict on {self.topic}: foreign publisher now '
                    f'{", ".join(describe(e) for e in named)}')
        if was_named and not named:
            return (f'conflict on {self.topic} gone: only the allowed publishers remain'
                    if not foreign else
                    f'conflict on {self.topic}: only publishers of nodes not known yet remain')
        if foreign and not was:
            return (f'a publisher on {self.topic} whose node is not known yet '
                    f'({", ".join(describe(e) for e in foreign)}): held until it is')
        if was and not foreign:
            return f'the new publisher on {self.topic} is an allowed node'
        return None

    def _twins(self, eps: list[Endpoint]) -> set[Endpoint]:
        # An allowed name behind more than one participant: a second graph with the same node
        # names on this domain (two benches opted in to one network). Every one of them is
        # foreign: this side cannot tell which is its own. A participant of this machine whose
        # process is gone is a killed node's leftover, announced until its lease runs out:
        # not counted.
        out: set[Endpoint] = set()
        for name in self.allowed:
            mine = [e for e in eps if e.node == name]
            parts = {}
            for e in mine:
                parts.setdefault(e.participant, e)
            live = [e for e in parts.values()
                    if e.host_id != self.host_id or e.pid is None or self._alive(e.pid)]
            if len(live) > 1:
                out.update(e for e in mine if e.participant in {x.participant for x in live})
        return out

    def status(self) -> str:
        """For ``~/status``: ``'none'`` or the foreign publishers."""
        if not self.enabled:
            return 'not checked'
        return ', '.join(describe(e) for e in self.foreign) if self.foreign else 'none'
