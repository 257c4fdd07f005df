"""``pmsm launch``: start the node graph, every node its own process, and supervise it.

::

    pmsm launch [--clock lockstep|wall] [--hardware] [--record DIR] [--view]
                [--compose none|loop]
                [--config graph.yaml] [--log-dir DIR] [--set NODE.PARAM=VALUE ...]
                [--duration S]

Each node of ``config/graph.yaml`` runs as ``<exe> --ros-args -r __ns:=/pmsm --params-file
...`` (see :mod:`pmsm_bringup.graph`). The launcher waits until every node and service is on
the graph (a small rclpy node of its own, :class:`pmsm_bringup.graph.ros_client.GraphClient`),
prints ``graph ready``, and then watches the processes: a node that dies stops the whole graph
with a message naming it and exit code 1; Ctrl-C, SIGTERM or SIGHUP stop it with exit code 0.
Either way every process gets SIGINT, then SIGTERM and SIGKILL after grace periods, and is
reaped. The graph itself is a :class:`pmsm_bringup.graph.GraphSession`.

``--compose loop`` (or ``graph.compose: loop``) runs the plant and the controller as two nodes
of one process (``pmsm_loop``, :mod:`pmsm_bringup.composed_loop_node`), same names, parameters,
services and topics.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from ..graph import (
    CLOCKS,
    COMPOSE,
    GraphError,
    GraphSession,
    NodeDied,
    TerminationRequested,
    raise_on_termination,
)
from .args import add_network_argument, add_profile_argument, parse_sets

__all__ = ['add_launch_arguments', 'run_launch']


def default_log_dir() -> Path:
    return Path('log') / f'launch-{time.strftime("%Y%m%dT%H%M%S", time.gmtime())}-{os.getpid()}'


def add_launch_arguments(p: argparse.ArgumentParser) -> None:
    add_profile_argument(p)
    add_network_argument(p)
    p.add_argument('--clock', choices=CLOCKS, default='lockstep',
                   help='plant clock (default lockstep: deterministic)')
    p.add_argument('--hardware', action='store_true',
                   help='daq_bridge (NI USB-6008) in place of sim_plant')
    p.add_argument('--record', type=Path, metavar='DIR',
                   help='also run the recorder, writing a bag to DIR')
    p.add_argument('--view', action='store_true',
                   help='also run the live view: a Foxglove WebSocket server on '
                        'ws://127.0.0.1:8765 (view.host, view.port)')
    p.add_argument('--drift-watch', action='store_true',
                   help='also run the drift watch: is the model still the drive '
                        '(config/drift_watch.yaml, doc/drift.md)')
    p.add_argument('--compose', choices=COMPOSE, default=None,
                   help='loop: the plant and the controller in one process, one loop thread '
                        '(default: graph.compose of the graph config)')
    p.add_argument('--config', type=Path, metavar='YAML', help='graph.yaml to use')
    p.add_argument('--log-dir', type=Path, metavar='DIR',
                   help='node logs (default log/launch-<UTC time>-<pid>)')
    p.add_argument('--set', action='append', metavar='NODE.PARAM=VALUE',
                   help='a parameter override for one node (repeatable)')
    p.add_argument('--duration', type=float, metavar='S',
                   help='stop by itself after S seconds (default: run until Ctrl-C)')
    p.add_argument('--ready-timeout', type=float, metavar='S')


def run_launch(args: argparse.Namespace) -> int:
    def say(s: str) -> None:
        print(f'pmsm launch: {s}', file=sys.stderr, flush=True)

    if args.record is not None and args.record.exists():
        print(f'pmsm launch: {args.record} exists; give a new folder to --record',
              file=sys.stderr)
        return 2
    log_dir = args.log_dir or default_log_dir()
    try:
        sess = GraphSession(log_dir, args.config, clock=args.clock, hardware=args.hardware,
                            record=args.record, overrides=parse_sets(args.set), say=say,
                            ready_timeout=args.ready_timeout, view=args.view,
                            compose=args.compose, watch=args.drift_watch)
    except GraphError as exc:
        print(f'pmsm launch: {exc}', file=sys.stderr)
        return 2
    raise_on_termination()
    rc = 0
    try:
        took = sess.start()
        sess.close_client()
        print(f'pmsm launch: graph ready in {took:.1f} s ({", ".join(sess.node_names)}); '
              f'logs in {log_dir}', flush=True)
        sess.sup.wait_any(args.duration)
    except NodeDied as exc:
        print(f'pmsm launch: {exc}\npmsm launch: stopping the graph', file=sys.stderr)
        rc = 1
    except GraphError as exc:
        print(f'pmsm launch: {exc}', file=sys.stderr)
        rc = 1
    except (KeyboardInterrupt, TerminationRequested):
        say('stopping the graph')
    finally:
        codes = sess.stop()
        say('stopped: ' + ', '.join(f'{n}={c}' for n, c in codes.items()))
    return rc
