"""The graph's description and the parameter files of each node (no rclpy, no processes).

``config/graph.yaml`` of pmsm_bringup names the nodes (executable, package, per-node parameter
file, role), the namespace, the parameters common to every node and those set in lockstep;
:func:`load_graph_config` reads it.

:func:`graph_nodes` is the one place where the parameter files of a node are layered, used by
the ``pmsm`` launcher (:func:`pmsm_bringup.graph.node_specs`) and by the ROS 2 launch files
(``launch/pmsm_graph_launch.py``). Later files win::

    1. <work_dir>/common.yaml            /**: graph.common (generated)
    2. config/<node>.yaml                /**/<node>: the node's own defaults
    3. <work_dir>/<node>.overrides.yaml  /**/<node>: lockstep settings (graph.lockstep),
                                         the drive's (graph.on_hardware) or
                                         clock: wall for a simulated plant, the recorder's
                                         output, then the caller's overrides (generated, only
                                         when there is something to set)

The overrides are a node-specific key in a later file, not ``-p`` arguments: rcl ranks
node-specific keys above ``-p`` ones, so ``-p clock:=lockstep`` would lose against
``clock: wall`` in ``config/sim_plant.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

__all__ = ['GraphConfig', 'GraphError', 'NodeLaunch', 'NAMESPACE', 'CLOCKS', 'COMPOSE',
           'config_dir',
           'graph_nodes', 'load_graph_config', 'write_params_file']

NAMESPACE = '/pmsm'
CLOCKS = ('lockstep', 'wall')
COMPOSE = ('none', 'loop')
"""``graph.compose``: ``none`` (every node its own process) or ``loop`` (the plant and the
controller as two nodes of one process, ``graph.composed.loop``;
pmsm_bringup.composed_loop_node)."""


class GraphError(RuntimeError):
    """The graph could not be started or stopped as asked (message fit for the user)."""


def config_dir() -> Path:
    """The ``config/`` folder of pmsm_bringup (source tree or ``share/pmsm_bringup``)."""
    here = Path(__file__).resolve().parents[2] / 'config'
    if here.is_dir():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory('pmsm_bringup')) / 'config'
    except Exception as exc:  # noqa: BLE001 - any failure means: not found
        raise GraphError('cannot find the config/ folder of pmsm_bringup') from exc


@dataclass(frozen=True)
class GraphConfig:
    """The parsed ``graph.yaml``.

    Attributes
    ----------
    namespace : str
    nodes : dict
        node name -> {executable, package, config, role, hardware, nice}.
    recorder : dict
        The recorder's entry (same keys, and ``name``, ``output_parameter``), started on
        request only.
    view : dict
        The live view's entry (same keys, and ``name``), started on request only.
    watch : dict
        The drift watch's entry (same keys, and ``name``), started on request only.
    common : dict
        Parameters given to every node (``/**`` in a generated params file).
    lockstep : dict
        Parameters set per node when the plant runs in lockstep.
    on_hardware : dict
        Parameters set per node on the real drive (``graph.on_hardware``).
    services : list of str
        Relative service names that must exist before the graph counts as ready.
    ready_timeout : float [s]
    grace : float [s]
        SIGINT-to-SIGTERM grace period.
    source : Path
        The file read; ``config`` entries are relative to its folder.
    compose : str
        One of :data:`COMPOSE` (the default of ``pmsm launch --compose``).
    composed : dict
        composition name -> {name, package, executable, nodes: [node names]}.
    """

    namespace: str
    nodes: dict
    recorder: dict
    view: dict
    common: dict
    lockstep: dict
    services: list
    ready_timeout: float
    grace: float
    source: Path
    compose: str = 'none'
    composed: dict | None = None
    watch: dict | None = None
    on_hardware: dict | None = None

    @property
    def recorder_name(self) -> str:
        return str(self.recorder.get('name', 'recorder'))

    @property
    def view_name(self) -> str:
        return str(self.view.get('name', 'view'))

    @property
    def watch_name(self) -> str:
        return str((self.watch or {}).get('name', 'drift_watch'))


def _check_composition(path, where: str, e, nodes) -> None:
    """A ``graph.composed.<where>`` entry: its keys, and (with ``nodes``) that it names known
    nodes only."""
    if (not isinstance(e, dict) or 'executable' not in e
            or not isinstance(e.get('nodes'), list) or not e['nodes']
            or not isinstance(e.get('arguments', []), list)):
        raise GraphError(f'graph config {path}: graph.composed.{where} needs "executable" and a '
                         'list "nodes" (and "arguments" a list)')
    unknown = [n for n in e['nodes'] if nodes is not None and n not in nodes]
    if unknown:
        raise GraphError(f'graph config {path}: graph.composed.{where} names unknown '
                         f'node(s) {unknown}')


def load_graph_config(path: Path | str | None = None) -> GraphConfig:
    """Read ``graph.yaml`` (default: ``config/graph.yaml`` of pmsm_bringup).

    Raises
    ------
    GraphError
        Missing file or malformed content (message names the key at fault).
    """
    path = Path(path) if path else config_dir() / 'graph.yaml'
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise GraphError(f'cannot read graph config {path}: {exc.strerror}') from exc
    except yaml.YAMLError as exc:
        raise GraphError(f'graph config {path} is not valid YAML: {exc}') from exc
    if not isinstance(data, dict) or not isinstance(data.get('graph'), dict):
        raise GraphError(f'graph config {path}: top-level key "graph" missing')
    g = data['graph']
    nodes = g.get('nodes')
    if not isinstance(nodes, dict) or not nodes:
        raise GraphError(f'graph config {path}: graph.nodes must be a non-empty mapping')
    for name, entry in nodes.items():
        if not isinstance(entry, dict) or 'executable' not in entry:
            raise GraphError(f'graph config {path}: graph.nodes.{name} needs "executable"')
    compose = str(g.get('compose', 'none'))
    if compose not in COMPOSE:
        raise GraphError(f'graph config {path}: graph.compose {compose!r} is not one of '
                         f'{", ".join(COMPOSE)}')
    composed = dict(g.get('composed') or {})
    for name, entry in composed.items():
        _check_composition(path, name, entry, nodes)
        hw = entry.get('hardware')
        if hw is not None:
            if not isinstance(hw, dict):
                raise GraphError(f'graph config {path}: graph.composed.{name}.hardware must be '
                                 'a mapping')
            # a config without the drive's nodes still runs in simulation: the hardware
            # variant's nodes are checked when it is composed (_compose)
            _check_composition(path, f'{name}.hardware', {**entry, **hw}, None)
    return GraphConfig(
        namespace=str(g.get('namespace', NAMESPACE)),
        nodes=dict(nodes),
        recorder=dict(g.get('recorder') or {}),
        view=dict(g.get('view') or {}),
        watch=dict(g.get('drift_watch') or {}),
        common=dict(g.get('common') or {}),
        lockstep=dict(g.get('lockstep') or {}),
        on_hardware=dict(g.get('on_hardware') or {}),
        services=list(g.get('services') or []),
        ready_timeout=float(g.get('ready_timeout', 30.0)),
        grace=float(g.get('grace', 5.0)),
        source=path,
        compose=compose,
        composed=composed,
    )


def write_params_file(path: Path, parameters: dict, node: str = '/**') -> Path:
    """Write a ROS 2 parameter file ``{node: {ros__parameters: parameters}}``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({node: {'ros__parameters': dict(parameters)}},
                                   sort_keys=True))
    return path


@dataclass(frozen=True)
class NodeLaunch:
    """One node of a graph run: what to start and with which parameter files.

    Attributes
    ----------
    name : str
        Node name (``__node:=``).
    executable : str or tuple of str
        Console script name, or a full command (a list in graph.yaml).
    package : str
        The ROS package of the executable ('' when graph.yaml gives none).
    role : str
        Free label (``plant``, ``controller``, ``recorder``, ...).
    params_files : tuple of Path
        In order, later ones win (see the module docstring).
    nice : int, optional
    nodes : tuple of (name, role)
        A composed process: the nodes it holds (their own names: no ``__node:=`` rename);
        empty for a process of one node (``name``, ``role``).
    arguments : tuple of str
        Command-line arguments before the ROS arguments (``pmsm_loop --plant daq_bridge``).
    """

    name: str
    executable: str | tuple[str, ...]
    package: str
    role: str
    params_files: tuple[Path, ...]
    nice: int | None = None
    nodes: tuple[tuple[str, str], ...] = ()
    arguments: tuple[str, ...] = ()

    @property
    def members(self) -> tuple[tuple[str, str], ...]:
        """(node name, role) of every node of the process."""
        return self.nodes or ((self.name, self.role),)


def graph_nodes(cfg: GraphConfig, work_dir: Path, clock: str = 'lockstep',
                hardware: bool = False, record: Path | None = None,
                overrides: dict | None = None, view: bool = False,
                compose: str | None = None, watch: bool = False) -> list[NodeLaunch]:
    """The nodes of one graph run with their layered parameter files (module docstring).

    Parameters
    ----------
    cfg : GraphConfig
    work_dir : Path
        Where the generated parameter files go.
    clock : {'lockstep', 'wall'}
        Plant clock mode (ignored on hardware, which is wall clock by nature).
    hardware : bool
        Use the entries whose ``hardware`` flag is true in place of those marked
        ``hardware: false`` (daq_bridge instead of sim_plant).
    record : Path, optional
        Also start the recorder, writing its bag to this folder.
    overrides : dict, optional
        node name -> extra parameters (they win over everything else).
    view : bool
        Also start the live view (the Foxglove WebSocket server of ``graph.view``).
    watch : bool
        Also start the drift watch (``graph.drift_watch``, doc/drift.md).
    compose : {'none', 'loop'}, optional
        Run the nodes of ``graph.composed.<compose>`` as one process (their parameter files
        together, each keyed by its node's name); default ``graph.compose``.
    """
    if clock not in CLOCKS:
        raise GraphError(f'unknown clock {clock!r} (lockstep or wall)')
    compose = cfg.compose if compose is None else compose
    if compose not in COMPOSE:
        raise GraphError(f'unknown composition {compose!r} ({", ".join(COMPOSE)})')
    overrides = overrides or {}
    work_dir = Path(work_dir)
    common = write_params_file(work_dir / 'common.yaml', cfg.common)
    cdir = cfg.source.parent
    entries = dict(cfg.nodes)
    if record is not None:
        if not cfg.recorder:
            raise GraphError('graph config has no recorder entry')
        entries[cfg.recorder_name] = cfg.recorder
    if view:
        if not cfg.view:
            raise GraphError('graph config has no view entry')
        entries[cfg.view_name] = cfg.view
    if watch:
        if not cfg.watch:
            raise GraphError('graph config has no drift_watch entry')
        entries[cfg.watch_name] = cfg.watch
    out = []
    for name, e in entries.items():
        hw = e.get('hardware')
        if hw is not None and bool(hw) != hardware:
            continue
        files = [common]
        if e.get('config') and (cdir / e['config']).is_file():
            files.append(cdir / e['config'])
        params = {}
        if hardware:
            params.update((cfg.on_hardware or {}).get(name) or {})
        elif clock == 'lockstep':
            params.update(cfg.lockstep.get(name) or {})
        elif not hardware and e.get('role') == 'plant':
            params['clock'] = 'wall'
        if record is not None and name == cfg.recorder_name:
            params[cfg.recorder.get('output_parameter', 'output')] = str(record)
        params.update(overrides.get(name) or {})
        if params:
            files.append(write_params_file(work_dir / f'{name}.overrides.yaml', params,
                                           f'/**/{name}'))
        exe = e['executable']
        nice = e.get('nice')
        out.append(NodeLaunch(name=name,
                              executable=tuple(exe) if isinstance(exe, list) else str(exe),
                              package=str(e.get('package', '')), role=str(e.get('role', '')),
                              params_files=tuple(files),
                              nice=None if nice is None else int(nice)))
    if compose != 'none':
        out = _compose(cfg, out, compose, hardware)
    return out


def _compose(cfg: GraphConfig, out: list[NodeLaunch], compose: str,
             hardware: bool) -> list[NodeLaunch]:
    """Replace the nodes of ``graph.composed.<compose>`` by one process holding them."""
    entry = (cfg.composed or {}).get(compose)
    if entry is None:
        raise GraphError(f'graph config {cfg.source} has no graph.composed.{compose} entry')
    if hardware and isinstance(entry.get('hardware'), dict):
        # the same composition on the drive (graph.composed.<compose>.hardware)
        entry = {**entry, **entry['hardware']}
    names = [str(n) for n in entry['nodes']]
    by_name = {n.name: n for n in out}
    missing = [n for n in names if n not in by_name]
    if missing:
        where = 'on hardware' if hardware else 'in simulation'
        raise GraphError(f'--compose {compose}: node(s) {missing} do not run {where} '
                         f'(graph.composed.{compose}.nodes: {names})')
    parts = [by_name[n] for n in names]
    files: list[Path] = []
    for n in parts:
        for f in n.params_files:
            if f not in files:
                files.append(f)
    exe = entry['executable']
    nice = entry.get('nice')
    one = NodeLaunch(name=str(entry.get('name', f'pmsm_{compose}')),
                     executable=tuple(exe) if isinstance(exe, list) else str(exe),
                     package=str(entry.get('package', '')), role='composed',
                     params_files=tuple(files), nice=None if nice is None else int(nice),
                     nodes=tuple((n.name, n.role) for n in parts),
                     arguments=tuple(str(a) for a in entry.get('arguments') or ()))
    at = min(out.index(n) for n in parts)
    rest = [n for n in out if n.name not in names]
    rest.insert(at, one)
    return rest
