"""``pmsm experiment``: run one of the paper's tests on the node graph and print its metrics.

::

    pmsm experiment --test N --controller TYPE [--gains KP,KI,KD | --gains-file F]
                    [--ke KE --kde KDE] [--clock lockstep|wall] [--compose none|loop]
                    --out DIR [--json]

Without ``--gains`` or ``--gains-file`` the gains are those of the last tune
(``<ROS home>/pmsm/last_tune.json``, written by ``~/tune`` and ``pmsm tune``), else the
controller config's; stderr says which.

The graph (sim_plant and fstpid_controller, each its own process, or with ``--compose loop``
both in one ``pmsm_loop`` process; lockstep by default) is started and the test is run and
recorded by :func:`pmsm_bringup.experiments.runner.run_one`: ``DIR/<name>/`` gets ``bag/``,
``trace.npz`` and ``result.json``; with ``--json`` the result object is printed on stdout
(``metrics`` holds rise_time, overshoot_percent, settling_time, steady_state_error, iae in s,
%, s, rad/s, rad; a settling time of null means not settled within the test).

Exit codes: 0 done, 1 the run failed (a node died, a timeout, a refused parameter: the
partial bag is finalized and every process stopped), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from pmsm_common.drive import DRIVE

from pmsm_controller import controllers

from ..experiments import METRIC_KEYS, TESTS, make_experiment
from ..experiments.phases import default_gains, load_gains_file
from ..graph import (
    CLOCKS,
    COMPOSE,
    GraphError,
    NodeDied,
    TerminationRequested,
    raise_on_termination,
)
from .args import add_network_argument, add_profile_argument, comma_list, parse_sets

__all__ = ['add_experiment_arguments', 'run_experiment']


def add_experiment_arguments(p: argparse.ArgumentParser) -> None:
    add_profile_argument(p)
    add_network_argument(p)
    p.add_argument('--test', type=int, required=True, metavar='N', help='paper test 1, 2 or 3')
    p.add_argument('--controller', choices=controllers.names(), required=True)
    g = p.add_mutually_exclusive_group()
    g.add_argument('--gains', metavar='KP,KI,KD',
                   type=comma_list(float, length=3, minimum=0.0, what='gains KP,KI,KD'),
                   help='PID gains (V s/rad, V/rad, V s^2/rad); default: the last tune\'s '
                        '(<ROS home>/pmsm/last_tune.json), else the controller config\'s')
    g.add_argument('--gains-file', type=Path, metavar='JSON',
                   help='gains from a tuner summary (pmsm tune --json, or tune.json of a run)')
    p.add_argument('--ke', type=float, help='fuzzy error normalizing gain Ke [s/rad]')
    p.add_argument('--kde', type=float, help='fuzzy error-rate normalizing gain Kde [s^2/rad]')
    p.add_argument('--clock', choices=CLOCKS, default='lockstep')
    p.add_argument('--compose', choices=COMPOSE, default=None,
                   help='loop: the plant and the controller as two nodes of one process '
                        '(default: graph.compose of the graph config)')
    p.add_argument('--out', type=Path, required=True, metavar='DIR', help='output folder')
    p.add_argument('--name', help='sub-folder of this run (default test<N>_<controller>)')
    p.add_argument('--json', action='store_true', help='print the result as one JSON object')
    p.add_argument('--config', type=Path, metavar='YAML', help='graph.yaml to use')
    p.add_argument('--set', action='append', metavar='NODE.PARAM=VALUE',
                   help='a start-up parameter override (repeatable)')


def _fail(text: str, code: int = 2) -> int:
    print(f'pmsm experiment: {text}', file=sys.stderr)
    return code


def run_experiment(args: argparse.Namespace) -> int:
    from ..experiments.runner import run_one
    from ..graph import GraphSession

    if args.test not in TESTS:
        return _fail(f'unknown test {args.test}: the paper has Tests 1, 2 and 3')
    try:
        if args.gains:
            gains = dict(zip(('kp', 'ki', 'kd'), args.gains, strict=True))
        elif args.gains_file:
            gains = load_gains_file(args.gains_file)
        else:
            gains, origin = default_gains(args.config)
            print(f'pmsm experiment: no --gains: {origin}: '
                  + ', '.join(f'{k}={v:.6g}' for k, v in gains.items()), file=sys.stderr)
        for k in ('ke', 'kde'):
            v = getattr(args, k)
            if v is not None:
                if not (math.isfinite(v) and v > 0):
                    return _fail(f'--{k} must be a finite number > 0, got {v}')
                gains[k] = v
        overrides = parse_sets(args.set)
    except (ValueError, GraphError) as exc:
        return _fail(str(exc))
    name = args.name or f'test{args.test}_{args.controller}'
    if (args.out / name).exists():
        return _fail(f'{args.out / name} exists already: give a new --out folder')
    controller = {'mode': args.controller, **gains}

    def say(s: str) -> None:
        print(f'pmsm experiment: {s}', file=sys.stderr, flush=True)

    try:
        sess = GraphSession(args.out / name / 'logs', args.config, clock=args.clock,
                            overrides=overrides, say=say,
                            nodes=['sim_plant', 'fstpid_controller'],
                            compose=getattr(args, 'compose', None))
    except GraphError as exc:
        return _fail(str(exc))
    spv = float(sess.cfg.common.get('speed_per_volt', DRIVE.speed_per_volt))
    exp = make_experiment(args.test, spv)
    raise_on_termination()
    try:
        took = sess.start()
        say(f'graph ready in {took:.1f} s')
        result = run_one(sess, exp, controller, args.out, name, say)
    except NodeDied as exc:
        return _fail(f'{exc}\npmsm experiment: run aborted, every process stopped', 1)
    except GraphError as exc:
        return _fail(f'{exc}; run aborted, every process stopped', 1)
    except (KeyboardInterrupt, TerminationRequested):
        return _fail('interrupted; every process stopped', 130)
    except (OSError, ValueError) as exc:
        return _fail(f'{type(exc).__name__}: {exc}', 1)
    finally:
        sess.stop()
    if args.json:
        print(json.dumps(result))
    else:
        m = result['metrics']
        print(f'{name}: ' + ', '.join(f'{k}={m[k]}' for k in METRIC_KEYS))
    return 0
