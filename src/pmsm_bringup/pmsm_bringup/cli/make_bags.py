"""``pmsm make-bags [DIR]``: regenerate the reference bags (``make bags`` -> ``bags/``).

On one lockstep graph (sim_plant with the Table 1 model, fstpid_controller, identification,
acs_tuner, a recorder per bag):

1. ``identification_chirp/``: the identification run (chirp of eq. 1, then the step, square
   and sine validation inputs), recorded from rest; its model goes to the tuner;
2. the ACS tune of the PID gains on that model (Test 1's step under the normal load);
3. ``test<N>_pid/`` and ``test<N>_fstpid/`` (N = 1, 2, 3): the paper's tests with the tuned
   gains, FSTOPID at the controller's default Ke, Kde.

``DIR/manifest.json`` lists every bag with its settings and metrics. The bags hold the loop
topics, the controller's state and parameters (``/parameter_events``), so that
``pmsm replay-check`` reproduces every command and ``pmsm identify --bag`` re-identifies the
chirp run. An existing DIR is replaced only with ``--force``. Exit codes: 0 done, 1 a run
failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from pmsm_common.drive import DRIVE

from ..experiments import TESTS, make_experiment
from ..experiments.phases import DEMO, TUNER, Progress, identify_recorded, tune, tune_loop
from ..graph import GraphError, NodeDied, TerminationRequested, raise_on_termination

__all__ = ['add_make_bags_arguments', 'run_make_bags']


def add_make_bags_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('dir', nargs='?', type=Path, default=Path('bags'),
                   help='output folder (default bags/)')
    p.add_argument('--force', action='store_true', help='replace the bags already in DIR')
    p.add_argument('--config', type=Path, metavar='YAML', help='graph.yaml to use')


def run_make_bags(args: argparse.Namespace) -> int:
    from ..experiments.runner import run_one
    from ..graph import GraphSession

    say = Progress()
    out = args.dir
    names = ['identification_chirp'] + [f'test{n}_{v}' for n in TESTS for v in ('pid', 'fstpid')]
    if out.exists() and any((out / n).exists() for n in names) and not args.force:
        print(f'pmsm make-bags: {out} already holds reference bags; --force replaces them',
              file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix='pmsm_bags_'))
    ov = {'identification': {**DEMO['identification'], 'figures': False, 'reset_plant': True,
                             'model_path': str(work / 'model.yaml')}}
    try:
        sess = GraphSession(work / 'logs', args.config, clock='lockstep', overrides=ov,
                            say=say)
    except GraphError as exc:
        print(f'pmsm make-bags: {exc}', file=sys.stderr)
        return 2
    spv = float(sess.cfg.common.get('speed_per_volt', DRIVE.speed_per_volt))
    raise_on_termination()
    manifest = {'generated': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
                'command': 'pmsm make-bags ' + str(out), 'speed_per_volt': spv, 'bags': {}}
    rc = 0
    try:
        sess.start()
        say('graph ready')
        c = sess.client
        ctrl = sess.node('controller')
        tuner = sess.node('tuner')
        defaults = c.get_parameters(ctrl, ['ke', 'kde'])
        say('identification run ...')
        idres = identify_recorded(sess, work / 'identification_chirp' / 'bag')
        manifest['bags']['identification_chirp'] = {'kind': 'identification', 'model': idres}
        say(f'identified {idres.get("best")}: num={idres.get("num")} den={idres.get("den")}')
        from ..graph.ros_client import ProgressLog

        progress = ProgressLog(c, f'{tuner}/progress')
        tuned = tune(c, tuner, progress, {**TUNER['pid'], **tune_loop(idres, spv)}, 'tune (pid)')
        gains = {k: float(v) for k, v in tuned['gains'].items()}      # b with Kp, Ki, Kd
        manifest['tune'] = {k: tuned.get(k) for k in ('gains', 'cost', 'evaluations')}
        say('tuned: ' + ', '.join(f'{k}={v:.5g}' for k, v in gains.items()))
        for n in TESTS:
            exp = make_experiment(n, spv)
            for v, params in (('pid', {'mode': 'pid', **gains}),
                              ('fstpid', {'mode': 'fstpid', **gains, **defaults})):
                res = run_one(sess, exp, params, work, f'test{n}_{v}')
                manifest['bags'][f'test{n}_{v}'] = {
                    'kind': 'experiment', 'test': n, 'controller': params,
                    'metrics': res['metrics'], 'samples': res['samples']}
                say(f'test{n}_{v}: {res["samples"]} samples')
    except NodeDied as exc:
        print(f'pmsm make-bags: {exc}', file=sys.stderr)
        rc = 1
    except GraphError as exc:
        print(f'pmsm make-bags: {exc}', file=sys.stderr)
        rc = 1
    except (KeyboardInterrupt, TerminationRequested):
        print('pmsm make-bags: interrupted', file=sys.stderr)
        rc = 130
    finally:
        sess.stop()
    if rc == 0:
        out.mkdir(parents=True, exist_ok=True)
        for name in names:
            src = work / name / 'bag'
            dst = out / name
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst)
        (out / 'manifest.json').write_text(json.dumps(manifest, indent=2) + '\n')
        size = sum(f.stat().st_size for f in out.rglob('*') if f.is_file())
        say(f'{len(names)} bags in {out} ({size / 1e6:.2f} MB)')
        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f'pmsm make-bags: logs and partial bags kept in {work}', file=sys.stderr)
    return rc
