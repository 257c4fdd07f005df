"""Shared builder of the pmsm node graph for ROS 2 launch files (sim and hardware).

Reads ``config/graph.yaml`` of pmsm_bringup (the same file ``pmsm launch`` reads) and makes one
``launch_ros.actions.Node`` per node, under the namespace of the file (``/pmsm``), with the
parameter files of :func:`pmsm_bringup.graph.graph_nodes`: the very layering the ``pmsm``
launcher passes (generated ``common.yaml``, ``config/<node>.yaml``, an overrides file keyed
``/**/<node>`` with the lockstep or wall clock and the recorder's output).

Private by default: every node gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ROS
domain id of this machine's own (:func:`pmsm_common.dds.private_graph`) unless the launch's
environment sets them or ``network:=true`` (subnet discovery); the launch log says which.

``profile:=NAME|PATH`` picks the drive profile of every node: ``$PMSM_PROFILE`` in each node's
environment (the nodes read it once at start), and the profile's ``/**`` parameter file
(``config/profiles/<name>.yaml``) first in each node's parameter list.

Arguments: ``clock:=lockstep|wall``, ``record:=DIR`` (also the recorder), ``drift_watch:=true``
(also the drift watch, doc/drift.md), ``view:=true`` (also
the live view: a Foxglove WebSocket server on ws://127.0.0.1:8765, config/view.yaml),
``secure:=true`` (DDS Security, enforced: each node in its enclave ``/pmsm/<node>`` of the
keystore ``$ROS_SECURITY_KEYSTORE``, made from config/security/policy.xml, doc/safety.md;
refused where the Fast DDS library has no security plugins).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from pmsm_bringup.graph import graph_nodes, load_graph_config
from pmsm_common.dds import DOMAIN_ENV, RANGE_ENV, private_graph, security_available


def _nodes(context, hardware: bool):
    share = get_package_share_directory('pmsm_bringup')
    cfg = load_graph_config(os.path.join(share, 'config', 'graph.yaml'))
    clock = LaunchConfiguration('clock').perform(context)
    record = LaunchConfiguration('record').perform(context)
    profile = LaunchConfiguration('profile').perform(context).strip()
    network = LaunchConfiguration('network').perform(context).lower() in ('1', 'true', 'yes')
    base = dict(os.environ)
    line = private_graph(network=network, env=base)
    have = security_available()
    env, first = {RANGE_ENV: base[RANGE_ENV], DOMAIN_ENV: base[DOMAIN_ENV]}, []
    if profile:
        if profile.endswith(('.yaml', '.yml')) or os.sep in profile:
            profile = os.path.abspath(profile)
        env['PMSM_PROFILE'] = profile
        packaged = os.path.join(share, 'config', 'profiles', f'{profile}.yaml')
        if os.path.isfile(packaged):
            first.append(packaged)
    view = LaunchConfiguration('view').perform(context) == 'true'
    watch = LaunchConfiguration('drift_watch').perform(context) == 'true'
    secure = LaunchConfiguration('secure').perform(context) == 'true'
    if secure:
        if have is False:
            raise RuntimeError('secure:=true: this install\'s Fast DDS has no DDS Security '
                               'plugins (doc/security.md)')
        if not os.environ.get('ROS_SECURITY_KEYSTORE'):
            raise RuntimeError('secure:=true needs ROS_SECURITY_KEYSTORE (doc/safety.md)')
        env.update(ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce')
    work = Path(tempfile.mkdtemp(prefix='pmsm_launch_'))
    note = {True: 'DDS security available', False: 'DDS security unavailable in this '
            'install (doc/security.md)', None: 'DDS security: no Fast DDS library found'}[have]
    # a positive nice (the view yields the CPU to the loop) needs no privilege; a negative
    # one (the recorder's) does, and is left to `pmsm launch`, which drops it without
    # (a composed process, graph.compose: loop, keeps its nodes' own names: no name remap)
    nodes = [Node(package=n.package, executable=n.executable,
                  arguments=list(n.arguments) or None,
                  name=None if n.nodes else n.name,
                  namespace=cfg.namespace,
                  parameters=first + [str(f) for f in n.params_files],
                  additional_env=env, output='screen', emulate_tty=True,
                  ros_arguments=(['--enclave', f'{cfg.namespace}/{n.name}'] if secure
                                 else None),
                  prefix=f'nice -n {n.nice}' if n.nice and n.nice > 0 else None)
            for n in graph_nodes(cfg, work, clock=clock, hardware=hardware,
                                 record=Path(record) if record else None,
                                 view=view, watch=watch)]
    return [LogInfo(msg=f'pmsm: {line}; {note}'), *nodes]


def graph_description(hardware: bool) -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('clock', default_value='wall' if hardware else 'lockstep',
                              description='plant clock: lockstep (deterministic) or wall'),
        DeclareLaunchArgument('profile', default_value='usb6008' if hardware else '',
                              description='drive profile (name or .yaml path; "" = '
                                          '$PMSM_PROFILE or fast_daq)'),
        DeclareLaunchArgument('network', default_value='false',
                              description='discovery across the subnet (default: this '
                                          'machine only)'),
        DeclareLaunchArgument('record', default_value='',
                              description='bag directory for the recorder ("" = no recorder)'),
        DeclareLaunchArgument('view', default_value='false', choices=['true', 'false'],
                              description='true: also the live view (Foxglove WebSocket '
                                          'server, ws://127.0.0.1:8765)'),
        DeclareLaunchArgument('drift_watch', default_value='false', choices=['true', 'false'],
                              description='true: also the drift watch (config/'
                                          'drift_watch.yaml, doc/drift.md)'),
        DeclareLaunchArgument('secure', default_value='false', choices=['true', 'false'],
                              description='true: DDS Security enforced, one enclave per node '
                                          '(needs ROS_SECURITY_KEYSTORE; doc/safety.md)'),
        OpaqueFunction(function=lambda context: _nodes(context, hardware)),
    ])
