"""A started and ready node graph: start every node, wait until the graph is ready, stop it.

:class:`GraphSession` is what ``pmsm launch``, ``pmsm experiment``, ``pmsm demo`` and
``pmsm make-bags`` run on: the nodes of ``graph.yaml`` (:func:`~.supervisor.node_specs`), each
its own process under a :class:`~.supervisor.Supervisor`, and a small ROS node of the
launcher's own (:class:`~.ros_client.GraphClient`, imported when the graph starts) that waits
until every node and service is present and then talks to the graph.
"""

from __future__ import annotations

import time
from pathlib import Path

from .config import GraphError, load_graph_config
from .supervisor import Supervisor, node_specs

__all__ = ['GraphSession']


class GraphSession:
    """Start the graph, wait until it is ready, stop it on exit.

    Parameters
    ----------
    log_dir : Path
        Node logs and the generated common parameter file.
    config : Path, optional
        graph.yaml (default: the package's).
    clock : {'lockstep', 'wall'}
    hardware : bool
    record : Path, optional
        Start the recorder into this bag folder too.
    view : bool
        Start the live view (Foxglove WebSocket server) too.
    overrides : dict
        node -> {param: value}.
    say : callable
        Progress messages.
    """

    def __init__(self, log_dir: Path, config: Path | None = None, clock: str = 'lockstep',
                 hardware: bool = False, record: Path | None = None,
                 overrides: dict | None = None, say=None, ready_timeout: float | None = None,
                 nodes: list[str] | None = None, view: bool = False,
                 compose: str | None = None, watch: bool = False) -> None:
        self.cfg = load_graph_config(config)
        self.clock = 'wall' if hardware else clock
        self.log_dir = Path(log_dir)
        self.specs = node_specs(self.cfg, self.log_dir, clock=clock, hardware=hardware,
                                record=record, overrides=overrides, view=view,
                                compose=compose, watch=watch)
        if nodes is not None:
            known = {m for s in self.specs for m, _ in s.members} | {s.name for s in self.specs}
            unknown = set(nodes) - known
            if unknown:
                raise GraphError(f'unknown node(s) {sorted(unknown)} in {self.cfg.source}')
            self.specs = [s for s in self.specs
                          if s.name in nodes or any(m in nodes for m, _ in s.members)]
        self.say = say or (lambda s: None)
        self.ready_timeout = ready_timeout or self.cfg.ready_timeout
        self.sup = Supervisor(self.log_dir, self.cfg.namespace, grace=self.cfg.grace)
        self.client = None

    @property
    def node_names(self) -> list[str]:
        """The ROS nodes of the graph (a composed process contributes each of its nodes)."""
        return [m for s in self.specs for m, _ in s.members]

    def node(self, role: str) -> str:
        """Name of the (first) node of ``role`` (``plant``, ``controller``, ``tuner``, ...)."""
        for s in self.specs:
            for m, r in s.members:
                if r == role:
                    return m
        raise GraphError(f'the graph has no {role} node ({", ".join(self.node_names)})')

    def services(self) -> list[str]:
        names = set(self.node_names)
        return [s for s in self.cfg.services if s.split('/')[0] in names]

    def start(self) -> float:
        """Start every node and wait for readiness; returns the seconds it took."""
        from .ros_client import GraphClient

        t0 = time.monotonic()
        self.sup.start_all(self.specs)
        self.say(f'started {len(self.specs)} processes: '
                 + ', '.join(f'{n}[{p}]' for n, p in self.sup.pids().items()))
        self.client = GraphClient(self.cfg.namespace, guard=self.sup.check)
        self.client.wait_ready(self.node_names, self.services(), self.ready_timeout)
        return time.monotonic() - t0

    def close_client(self) -> None:
        """End the session's own helper node (``pmsm launch`` once the graph is ready: it
        only supervises processes from then on, and leaves the graph to the nodes)."""
        if self.client is not None:
            self.client.close()
            self.client = None

    def start_extra(self, spec, nodes: list[str], timeout: float = 20.0) -> None:
        """Start one more process (a recorder per experiment) and wait for its node."""
        self.sup.start(spec)
        self.client.wait_ready(nodes, [], timeout)

    def stop(self) -> dict:
        codes = {}
        try:
            if self.client is not None:
                self.client.close()
                self.client = None
        finally:
            codes = self.sup.stop()
        return codes

    def __enter__(self) -> GraphSession:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
