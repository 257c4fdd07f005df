"""Shared builder of the pmsm node graph for ROS 2 launch files (sim and hardware).

Reads ``config/graph.yaml`` of pmsm_bringup (the same file ``pmsm launch`` reads) and makes one
``launch_ros.actions.Node`` per node, under the namespace of the file (``/pmsm``), each with
the parameter files ``common.yaml`` (generated from ``graph.common``), ``config/<node>.yaml``
and an overrides file keyed ``/**/<node>`` (lockstep clock, the recorder's output), in that
order, exactly as the ``pmsm`` launcher passes them.
"""

from __future__ import annotations

import os
import tempfile

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _write(path: str, key: str, params: dict) -> str:
    with open(path, 'w') as fh:
        yaml.safe_dump({key: {'ros__parameters': params}}, fh)
    return path


def _nodes(context, hardware: bool):
    share = get_package_share_directory('pmsm_bringup')
    cdir = os.path.join(share, 'config')
    with open(os.path.join(cdir, 'graph.yaml')) as fh:
        g = yaml.safe_load(fh)['graph']
    clock = LaunchConfiguration('clock').perform(context)
    record = LaunchConfiguration('record').perform(context)
    tmp = tempfile.mkdtemp(prefix='pmsm_launch_')
    common = _write(os.path.join(tmp, 'common.yaml'), '/**', g.get('common') or {})
    entries = dict(g['nodes'])
    if record:
        entries[g['recorder'].get('name', 'recorder')] = g['recorder']
    actions = []
    for name, e in entries.items():
        hw = e.get('hardware')
        if hw is not None and bool(hw) != hardware:
            continue
        files = [common]
        if e.get('config') and os.path.isfile(os.path.join(cdir, e['config'])):
            files.append(os.path.join(cdir, e['config']))
        over = {}
        if not hardware and clock == 'lockstep':
            over.update((g.get('lockstep') or {}).get(name) or {})
        elif not hardware and e.get('role') == 'plant':
            over['clock'] = 'wall'
        if e.get('role') == 'recorder':
            over[e.get('output_parameter', 'output')] = record
        if over:
            files.append(_write(os.path.join(tmp, f'{name}.overrides.yaml'), f'/**/{name}',
                                over))
        actions.append(Node(package=e['package'], executable=e['executable'], name=name,
                            namespace=g.get('namespace', '/pmsm'), parameters=files,
                            output='screen', emulate_tty=True))
    return actions


def graph_description(hardware: bool) -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('clock', default_value='wall' if hardware else 'lockstep',
                              description='plant clock: lockstep (deterministic) or wall'),
        DeclareLaunchArgument('record', default_value='',
                              description='bag directory for the recorder ("" = no recorder)'),
        OpaqueFunction(function=lambda context: _nodes(context, hardware)),
    ])
