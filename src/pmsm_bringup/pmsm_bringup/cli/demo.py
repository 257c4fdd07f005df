"""``pmsm demo``: the main job. Identify, tune, run Tests 1-3 with PID and FSTOPID, report.

::

    pmsm demo [--clock lockstep|wall] [--plant lti|physical] [--runs DIR] [--short]
              [--no-fuzzy-tune]

One new folder per run, ``runs/<UTC time>/`` (never overwritten). In order, on one graph
(every node its own process, lockstep by default):

1. start the graph and wait until it is ready;
2. ``identification/identify`` (chirp of eq. 1, NLS fit, validation), recorded to
   ``identification/bag``; the chosen model goes to the tuner (``model.num``, ``model.den``);
3. ``acs_tuner/tune`` for the PID gains (mode pid); they are set on the controller;
4. ``acs_tuner/tune`` again with Ke and Kde tuned too (mode fstpid), unless
   ``--no-fuzzy-tune``;
5. Tests 1-3, each with the ACS-PID, with FSTOPID at the default Ke, Kde, and with FSTOPID at
   the ACS-tuned gains: nine 3 s experiments, each recorded into ``experiments/<name>/bag``;
6. the report, ``report.md`` with ``figures/`` (:mod:`pmsm_bringup.experiments.report`).

The phases are library functions (:mod:`pmsm_bringup.experiments.phases`,
:mod:`pmsm_bringup.experiments.runner`); this module puts them in order.

``--plant physical`` runs ``sim_plant`` with ``model: physical`` (the PMSM with the drive's
loops, ``pmsm_daq_bridge.physical``) in place of the Table 1 transfer function; after the
tests the same gains run offline on the identified model (:mod:`pmsm_bringup.experiments.sim_gap`,
``sim_gap.json``) and the report shows the gap.

``--compare PROFILE`` runs the same job once more, at that drive profile (its own process
and graph), into ``compare/<time>/`` of the run folder, and the report's section 6 puts the two
side by side: settling, overshoot and IAE of every experiment, the discrete margins of each
ACS-PID loop and the time-optimal settling bound at each rate (``pmsm demo --profile usb6008
--compare fast_daq``: what the USB-6008's rate costs).

``--selftune`` adds, offline after the graph, the trial of
:mod:`pmsm_bringup.experiments.selftune` (``selftune.json``, the report's section 7).

``--short`` shortens every horizon (chirp, validation, ACS colony, 1 s tests) for the test
suite; the path is the same. Exit codes: 0 done, 1 a phase failed (message says which; every
process stopped, partial bags finalized, the report of what was done written), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from pmsm_common.drive import DRIVE

from ..experiments import TESTS
from ..experiments.phases import (
    DEMO,
    SHORT,
    TUNER,
    Progress,
    identify_recorded,
    new_run_dir,
    tune,
    tune_loop,
)
from ..graph import CLOCKS, GraphError, NodeDied, TerminationRequested, raise_on_termination
from .args import add_network_argument, add_profile_argument, comma_list, parse_sets

__all__ = ['add_demo_arguments', 'run_demo']


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    add_profile_argument(p)
    add_network_argument(p)
    p.add_argument('--clock', choices=CLOCKS, default='lockstep')
    p.add_argument('--plant', choices=['lti', 'physical'], default='lti',
                   help='simulated plant: the Table 1 model (lti) or the physical drive model')
    p.add_argument('--runs', type=Path, default=Path('runs'), metavar='DIR',
                   help='parent of the run folders (default runs/)')
    p.add_argument('--short', action='store_true',
                   help='short horizons everywhere (the test suite uses this)')
    p.add_argument('--no-fuzzy-tune', action='store_true',
                   help='skip the ACS tune of Ke, Kde for FSTOPID')
    p.add_argument('--tests', type=comma_list(int, choices=TESTS, what='tests'),
                   default=list(TESTS), metavar='LIST', help='tests to run (default 1,2,3)')
    p.add_argument('--config', type=Path, metavar='YAML', help='graph.yaml to use')
    p.add_argument('--set', action='append', metavar='NODE.PARAM=VALUE',
                   help='a start-up parameter override (repeatable)')
    p.add_argument('--selftune', action='store_true',
                   help='then, offline, FSTOPID against the fixed PID on changed inertia and '
                        'load (tuned on one set, judged on a held-out one; the report\'s '
                        'section 7; pmsm selftune)')
    p.add_argument('--compare', metavar='PROFILE',
                   help='then the same job at another drive profile (name or YAML), in '
                        'compare/ of the run folder; the report puts both side by side')


def _prewarm() -> None:
    """Import the heavy modules of the later phases while the graph starts (seconds each on
    a busy machine: scipy.signal, matplotlib, python-control, the bag type store)."""
    try:
        import matplotlib

        matplotlib.use('Agg')
        import control  # noqa: F401
        import matplotlib.pyplot  # noqa: F401
        import pmsm_acs_tuner.metrics  # noqa: F401
        import pmsm_daq_bridge.plant  # noqa: F401
        from rosbags.typesys import Stores, get_typestore

        get_typestore(Stores.ROS2_JAZZY)
    except Exception:  # noqa: BLE001 - only a head start; the phases import what they need
        pass


def _warm_tuner(log: Path) -> list:
    from ..warm import start

    try:
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, 'ab') as out:
            return start(['tuner'], log=out)
    except OSError:
        return []     # only a head start: the tuner compiles what it needs itself


def _compare_run(args: argparse.Namespace, run: Path, say) -> str | None:
    """The same demo at ``args.compare`` in ``run/compare/``; its folder relative to ``run``
    (None when it failed)."""
    import subprocess

    cmd = [sys.executable, '-m', 'pmsm_bringup.cli', 'demo', '--profile', args.compare,
           '--runs', str(run / 'compare'), '--clock', args.clock, '--plant', args.plant,
           '--tests', ','.join(str(n) for n in args.tests)]
    cmd += ['--short'] * bool(args.short) + ['--no-fuzzy-tune'] * bool(args.no_fuzzy_tune)
    cmd += ['--network'] * bool(getattr(args, 'network', False))
    if args.config:
        cmd += ['--config', str(args.config)]
    for item in args.set or ():
        cmd += ['--set', item]
    say(f'compare: the same job at drive profile {args.compare} ...')
    rc = subprocess.run(cmd, check=False).returncode
    done = sorted((run / 'compare').glob('*/run.json'))
    if rc != 0 or not done:
        print(f'pmsm demo: the comparison at {args.compare} exited {rc}', file=sys.stderr)
        return None
    return str(done[-1].parent.relative_to(run))


def run_demo(args: argparse.Namespace) -> int:
    import threading

    from ..experiments import make_experiment
    from ..experiments.report import write_report
    from ..experiments.runner import run_one
    from ..graph import GraphSession

    say = Progress()
    tests = list(dict.fromkeys(args.tests))
    try:
        overrides = parse_sets(args.set)
        run = new_run_dir(args.runs)
    except (GraphError, OSError) as exc:
        print(f'pmsm demo: {exc}', file=sys.stderr)
        return 2
    # absolute: the identification node takes a relative model_path or figure_dir under its
    # ROS home (never the current folder), so a run folder given relative put the model and
    # the figures under ~/.ros, and the report showed none
    ident_dir = run.resolve() / 'identification'
    ov = {'identification': {'model_path': str(ident_dir / 'model.yaml'),
                             'figure_dir': str(ident_dir / 'figures'),
                             'reset_plant': True}}
    if args.plant == 'physical':
        ov['sim_plant'] = {'model': 'physical'}
    for node, vals in (SHORT if args.short else DEMO).items():
        if isinstance(vals, dict):
            ov.setdefault(node, {}).update(vals)
    for node, vals in overrides.items():
        ov.setdefault(node, {}).update(vals)
    meta = {'command': 'pmsm demo ' + ' '.join(shlex.quote(a) for a in sys.argv[2:]),
            'started': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
            'clock': args.clock, 'plant': args.plant, 'short': bool(args.short),
            'profile': {'name': DRIVE.name, 'path': DRIVE.path, 'rate_hz': DRIVE.rate_hz,
                        'device': DRIVE.timing.device,
                        'io_delay_ms': DRIVE.timing.io_delay_s * 1e3,
                        'io_jitter_ms': DRIVE.timing.io_jitter_s * 1e3},
            'phases': {}, 'errors': [],
            'overrides': ov}
    say(f'run folder {run}')
    try:
        sess = GraphSession(run / 'logs', args.config, clock=args.clock, overrides=ov,
                            say=say)
    except GraphError as exc:
        print(f'pmsm demo: {exc}', file=sys.stderr)
        return 2
    spv = float(sess.cfg.common.get('speed_per_volt', DRIVE.speed_per_volt))
    meta['speed_per_volt'] = spv
    raise_on_termination()
    threading.Thread(target=_prewarm, name='prewarm', daemon=True).start()
    # the tuner's kernels compile (or load) on the other core while the graph starts and
    # identifies; the tune waits for them (pmsm_bringup.warm)
    helpers = _warm_tuner(run / 'logs' / 'warm.log')
    rc = 0
    t_all = time.monotonic()

    def phase(name: str, t0: float) -> None:
        meta['phases'][name] = round(time.monotonic() - t0, 3)

    try:
        t0 = time.monotonic()
        say('starting the graph: ' + ', '.join(s.name for s in sess.specs))
        sess.start()
        phase('start graph', t0)
        say(f'graph ready ({meta["phases"]["start graph"]:.1f} s)')
        c = sess.client
        ctrl = sess.node('controller')
        plant = sess.node('plant')
        tuner = sess.node('tuner')
        # FSTOPID's own gains at the controller's defaults (every one but Kp, Ki, Kd), read
        # before any tune sets them: the 'fstpid' variant sets each explicitly
        from pmsm_controller import controllers

        defaults = c.get_parameters(ctrl, [g for g in controllers.get('fstpid').gains
                                           if g not in ('kp', 'ki', 'kd')])
        # A lockstep loop runs flat out: keep the plant paused unless a phase needs it, so
        # that the tuner gets the CPU.
        c.set_parameters(plant, {'paused': True})

        # -- identification ---------------------------------------------------------------
        t0 = time.monotonic()
        say('identify: chirp, fit, validation ...')
        idres = identify_recorded(sess, ident_dir / 'bag', say=say)
        (run / 'identify.json').write_text(json.dumps(idres, indent=2) + '\n')
        phase('identify', t0)
        say(f'identify: {idres.get("best")} num={idres.get("num")} den={idres.get("den")}')

        # -- tuning -----------------------------------------------------------------------
        from ..graph.ros_client import ProgressLog

        t0 = time.monotonic()
        progress = ProgressLog(c, f'{tuner}/progress')
        loop = tune_loop(idres, spv, args.plant)
        say('tune: ACS on the PID gains ...')
        tune_pid = tune(c, tuner, progress, {**TUNER['pid'], **loop}, 'tune (pid)', sess,
                        run / 'tune' / 'pid' / 'bag')
        (run / 'tune_pid.json').write_text(json.dumps(tune_pid, indent=2) + '\n')
        phase('tune pid', t0)
        # the gains the tune left applied: verified on the plant, or backed off
        gains = {k: float(v) for k, v in (tune_pid.get('applied_gains') or
                                          tune_pid['gains']).items()}
        say('tune: ' + ', '.join(f'{k}={v:.5g}' for k, v in gains.items()))
        gains_f = None
        if not args.no_fuzzy_tune:
            t0 = time.monotonic()
            say('tune: ACS on Kp, Ki, Kd, Ke, Kde for FSTOPID ...')
            tune_f = tune(c, tuner, progress, {**TUNER['fstpid'], **loop}, 'tune (fstpid)',
                          sess, run / 'tune' / 'fstpid' / 'bag')
            (run / 'tune_fstpid.json').write_text(json.dumps(tune_f, indent=2) + '\n')
            phase('tune fstpid', t0)
            gains_f = {k: float(v) for k, v in (tune_f.get('applied_gains') or
                                                tune_f['gains']).items()}
            say('tune: ' + ', '.join(f'{k}={v:.5g}' for k, v in gains_f.items()))

        # -- experiments ------------------------------------------------------------------
        variants = [('pid', {'mode': 'pid', **gains}),
                    ('fstpid', {'mode': 'fstpid', **gains, **defaults})]
        if gains_f:
            variants.append(('fstpid_acs', {'mode': 'fstpid', **gains_f}))
        t0 = time.monotonic()
        kw = {'duration': SHORT['duration'], 't_step': SHORT['t_step']} if args.short else {}
        for n in tests:
            exp = make_experiment(n, spv, **kw)
            for v, params in variants:
                name = f'test{n}_{v}'
                res = run_one(sess, exp, params, run / 'experiments', name)
                m = res['metrics']
                st = m['settling_time']
                say(f'{name}: settling {"not settled" if st is None else f"{st:.4f} s"}, '
                    f'overshoot {m["overshoot_percent"]:.2f} %, iae {m["iae"]:.4g}')
        phase('experiments', t0)
    except NodeDied as exc:
        meta['errors'].append(str(exc).splitlines()[0])
        print(f'pmsm demo: {exc}\npmsm demo: stopping the graph', file=sys.stderr)
        rc = 1
    except GraphError as exc:
        meta['errors'].append(str(exc))
        print(f'pmsm demo: {exc}', file=sys.stderr)
        rc = 1
    except (OSError, ValueError, KeyError, TypeError) as exc:  # a bag or an answer unreadable
        meta['errors'].append(f'{type(exc).__name__}: {exc}')
        print(f'pmsm demo: {type(exc).__name__}: {exc}', file=sys.stderr)
        rc = 1
    except (KeyboardInterrupt, TerminationRequested):
        meta['errors'].append('interrupted')
        print('pmsm demo: interrupted; stopping the graph', file=sys.stderr)
        rc = 130
    finally:
        sess.stop()
        for h in helpers:
            if h.poll() is None:
                h.terminate()
            h.wait()
        say('graph stopped')
    if args.plant == 'physical' and rc == 0:
        try:
            from ..experiments.sim_gap import compute_gap

            t0 = time.monotonic()
            say('sim-to-model gap: the same gains on the identified model ...')
            kw = {'duration': SHORT['duration'], 't_step': SHORT['t_step']} if args.short \
                else {}
            compute_gap(run, spv, physical_drive=ov['sim_plant'].get('physical_drive') or None,
                        **kw)
            phase('sim gap', t0)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            meta['errors'].append(f'sim gap: {type(exc).__name__}: {exc}')
            print(f'pmsm demo: sim gap: {type(exc).__name__}: {exc}', file=sys.stderr)
            rc = 1
    if args.selftune and rc == 0:
        t0 = time.monotonic()
        say('self-tuning trial: inertia and load changed, held-out scenarios ...')
        from ..experiments.selftune import run_trial

        (run / 'selftune.json').write_text(json.dumps(
            [run_trial(p) for p in ('lti', 'physical')], indent=2) + '\n')
        phase('selftune', t0)
    if args.compare and rc == 0:
        t0 = time.monotonic()
        rel = _compare_run(args, run, say)
        if rel is None:
            meta['errors'].append(f'comparison at {args.compare} failed (see its output)')
            rc = 1
        else:
            meta['compare'] = rel
        phase(f'compare ({args.compare})', t0)
    try:
        t0 = time.monotonic()
        meta['seconds'] = round(time.monotonic() - t_all, 2)
        (run / 'run.json').write_text(json.dumps(meta, indent=2) + '\n')
        say('report: figures, margins, time-optimal bounds ...')
        path = write_report(run, speed_per_volt=spv)
        phase('report', t0)
        (run / 'run.json').write_text(json.dumps(meta, indent=2) + '\n')
        say(f'report: {path}')
        text = path.read_text()
        if "## 5. The paper's claim, measured" in text:
            print(text[text.index("## 5. The paper's claim, measured"):].rstrip())
    except Exception as exc:  # noqa: BLE001 - the report must not hide the run's own status
        print(f'pmsm demo: report failed: {type(exc).__name__}: {exc}', file=sys.stderr)
        rc = rc or 1
    print(str(run))
    return rc
