"""``pmsm selftune``: where self-tuning should pay, offline (no nodes).

::

    pmsm selftune [--plant lti,physical] [--out DIR] [--seed N] [--ants N --iterations N]
                  [--no-de] [--threads N] [--json]

Runs :func:`pmsm_bringup.experiments.selftune.run_trial` on each plant: the PID and FSTOPID
tuned (ACS, and differential evolution at the same budget) on one set of inertias and load
steps, judged on a held-out set. ``--out DIR`` writes ``DIR/selftune.json`` and
``DIR/selftune.md`` (a run folder's report then has it as section 7: ``pmsm report DIR``).
Exit codes: 0 done, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .args import comma_list

__all__ = ['add_selftune_arguments', 'run_selftune']


def add_selftune_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--plant', type=comma_list(str, choices=('lti', 'physical'), what='plants'),
                   default=['lti', 'physical'], metavar='LIST',
                   help='plants to run the trial on (default lti,physical)')
    p.add_argument('--out', type=Path, metavar='DIR', help='write selftune.json and .md here')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--ants', type=int, default=0, help='colony size (0: the default)')
    p.add_argument('--iterations', type=int, default=0, help='ACS iterations (0: the budget '
                   'per searched gain)')
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--no-de', action='store_true', help='without the differential-evolution '
                   'tunes')
    p.add_argument('--json', action='store_true', help='print the results as JSON')


def run_selftune(args: argparse.Namespace) -> int:
    from pmsm_acs_tuner.acs import AcsParams

    from ..experiments.report.selftune import write_trials
    from ..experiments.selftune import run_trial

    try:
        kw = {'seed': args.seed}
        if args.ants:
            kw['ants'] = args.ants
        if args.iterations:
            kw['iterations'] = args.iterations
        acs = AcsParams(**kw)
    except ValueError as exc:
        print(f'pmsm selftune: {exc}', file=sys.stderr)
        return 2
    trials = []
    for plant in dict.fromkeys(args.plant):
        print(f'pmsm selftune: {plant} ...', file=sys.stderr, flush=True)
        trials.append(run_trial(plant, acs=acs, seed=args.seed, threads=args.threads,
                                de=not args.no_de))
    lines: list[str] = []
    write_trials(lines.append, trials)
    text = '\n'.join(lines) + '\n'
    if args.out:
        try:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / 'selftune.json').write_text(json.dumps(trials, indent=2) + '\n')
            (args.out / 'selftune.md').write_text(text)
        except OSError as exc:
            print(f'pmsm selftune: {exc}', file=sys.stderr)
            return 2
    print(json.dumps(trials, indent=2) if args.json else text)
    return 0
