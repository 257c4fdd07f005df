"""The node graph: its description and parameter layering (:mod:`.config`), the process
launcher and supervisor (:mod:`.supervisor`), a started and ready graph (:mod:`.session`) and
the launcher's own small ROS node (:mod:`.ros_client`, imported only when a graph starts).

Everything a command needs is importable from here without rclpy.
"""

from .config import (
    CLOCKS,
    COMPOSE,
    NAMESPACE,
    GraphConfig,
    GraphError,
    NodeLaunch,
    config_dir,
    graph_nodes,
    load_graph_config,
    write_params_file,
)
from .session import GraphSession
from .supervisor import (
    NodeDied,
    NodeSpec,
    Supervisor,
    TerminationRequested,
    node_specs,
    raise_on_termination,
    resolve_executable,
    ros_argv,
)

__all__ = [
    'CLOCKS',
    'COMPOSE',
    'NAMESPACE',
    'GraphConfig',
    'GraphError',
    'GraphSession',
    'NodeDied',
    'NodeLaunch',
    'NodeSpec',
    'Supervisor',
    'TerminationRequested',
    'config_dir',
    'graph_nodes',
    'load_graph_config',
    'node_specs',
    'raise_on_termination',
    'resolve_executable',
    'ros_argv',
    'write_params_file',
]
