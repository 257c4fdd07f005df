"""``pmsm tune``: ACS-tune the controller gains for a model, offline (no ROS).

    pmsm tune [--num B,... --den A,... | --model physical-small-signal [--physical-drive FILE]]
              [--seed N] [--json] [--params-file YAML] [--set K=V]...
              [--scenarios FILE|paper|paper_full|none] [--combine sum|worst]
              [--held-out FILE|default|none]
    pmsm tune --evaluate KP,KI,KD [--paper-units]

The model is ``num/den`` in topic units (speed [rad/s] per command volt; default the drive
profile's nominal model, the paper's Table 1, times ``speed_per_volt``; ``--help`` prints
it), of any order (above ``pmsm_identification.lti.CANONICAL_MAX_ORDER`` it is realized from
its zeros and poles). ``--model physical-small-signal`` tunes on the physical drive model's
own small-signal model instead (:func:`pmsm_daq_bridge.physical.small_signal_ss`, order 9,
as a balanced state space, times ``speed_per_volt``; ``--physical-drive`` its parameter file,
default the packaged ``physical_drive.yaml``). Settings come
from the tuner's parameter YAML (``--params-file``, e.g. ``config/acs_tuner.yaml``), then
``--set name=value`` (the node's parameter names: ``acs.ants=40``, ``cost.kind=itae``...),
then the explicit options. The run is the very tune the ``acs_tuner`` node performs.

Scenarios (:mod:`pmsm_acs_tuner.scenarios`): by default each candidate is scored on the
paper's Tests 1-3 (``--scenarios paper``, weighted sum; ``--combine worst`` for the worst
case), with the required gain and phase margins (``cost.min_gain_margin_db`` 6 dB,
``cost.min_phase_margin_deg`` 45 deg); the held-out scenarios are scored after the tune and
are in the JSON as ``"held_out"`` (per scenario, and ``cost_ratio`` tuned/held-out), the tuned
set as ``"scenarios"``. ``--scenarios none`` tunes on the single step of ``loop.*``.

A tune (not ``--evaluate``) is recorded as the last tune in ``<ROS home>/pmsm/last_tune.json``
(:mod:`pmsm_acs_tuner.last_tune`), the gains ``pmsm experiment`` uses when given none.

Output: a summary (a progress bar on a terminal), or with ``--json`` one JSON object
``{"gains": {"kp", "ki", "kd"[, "ke", "kde"]}, "cost", "metrics", "j1", "evaluations",
"iterations", "seconds", "history", "history_fields", "settings"}``, gains in the topic units
(V s/rad, V/rad, V s^2/rad).

The loop runs at the drive profile's rate with its I/O delay (``--profile``; ``--set
loop.ts=..`` / ``loop.io_delay=..`` override them), and the search box of Kp, Ki, Kd follows
that sampled, delayed plant (:func:`pmsm_acs_tuner.tuner.bounded_encoding`). The answer
carries ``"margins"``: gain margin [dB], phase margin [deg], modulus margin and the largest
closed-loop pole of the gains on that loop. Gains that are unstable there are refused: one
line on stderr, exit 2, nothing recorded. So is a tune in which no candidate passed (the best
cost is ``cost.worst`` or more: none was stable, met the margins and settled): the line says
how many candidates were evaluated and what failed (unstable, below the margins, not
settled); with ``--json`` stdout has ``{"refused": true, "reason", "evaluations",
"failures", "most", "best_cost", "best_gains", ...}``.

``--evaluate`` scores given gains on the same loop instead of tuning, with the spectral radius
of the unsaturated linear loop and its margins; ``--paper-units`` reads them in the paper's
units (V per speed-volt, divided by ``speed_per_volt``). Exit codes: 0 ok, 1 the evaluated
gains do not give a settled loop, 2 bad input or refused gains (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from pmsm_common.drive import DRIVE

from pmsm_controller import controllers

from .args import add_profile_argument, comma_list

MODELS = {'physical-small-signal': "the physical drive model's own small-signal model "
                                   '(order 9, state space; pmsm_daq_bridge.physical)'}
"""Built-in models of ``--model``."""


def add_tune_arguments(p: argparse.ArgumentParser) -> None:
    add_profile_argument(p)
    p.add_argument('--num', type=comma_list(float), metavar='B,...',
                   help='model numerator, descending powers of s [rad/s per V] '
                        "(default: the drive profile's model x speed_per_volt)")
    p.add_argument('--den', type=comma_list(float), metavar='A,...',
                   help='model denominator, descending powers of s (default: the drive '
                        "profile's, " + ','.join(f'{c:g}' for c in DRIVE.model.den) + ')')
    p.add_argument('--model', choices=list(MODELS),
                   help='tune on a built-in model instead of --num/--den: '
                        + '; '.join(f'{k}: {v}' for k, v in MODELS.items()))
    p.add_argument('--physical-drive', type=Path, metavar='YAML',
                   help='physical drive parameter file of --model physical-small-signal '
                        '(default: the packaged physical_drive.yaml)')
    p.add_argument('--speed-per-volt', type=float, default=DRIVE.speed_per_volt,
                   help="rad/s per speed volt (default the drive profile's, 10 pi)")
    p.add_argument('--params-file', type=Path, metavar='YAML',
                   help='tuner parameter YAML (/**/acs_tuner: ros__parameters: ...)')
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help='a tuner parameter, e.g. acs.ants=40 (repeatable)')
    p.add_argument('--target', choices=controllers.names(),
                   help='; '.join(f'{t.name}: tune {", ".join(t.gains)}'
                                  for t in controllers.TYPES.values()))
    p.add_argument('--seed', type=int, help='ACS seed')
    p.add_argument('--ants', type=int, help='colony size')
    p.add_argument('--iterations', type=int, help='ACS iterations')
    p.add_argument('--horizon', type=float, help='simulated step horizon [s]')
    p.add_argument('--cost', choices=['j1', 'iae', 'ise', 'itae'], help='criterion')
    p.add_argument('--paper-encoding', action='store_true',
                   help="the paper's encoding: d.dddd per gain in V per speed-volt")
    p.add_argument('--evaluate', type=comma_list(float), metavar='KP,KI,KD',
                   help='score these gains instead of tuning (the target\'s gains, then b '
                        'where it is tuned; left out: loop.setpoint_weight)')
    p.add_argument('--paper-units', action='store_true',
                   help='--evaluate gains are in V per speed-volt (the paper)')
    p.add_argument('--scenarios', metavar='FILE|paper',
                   help='score candidates on a scenario set: paper (Tests 1-3, the default), '
                        'paper_full (their 3 s timing), a YAML file, or none (one step, '
                        'loop.*); NAME+uncertainty adds each scenario on the plant with 20 %% '
                        'less and more gain')
    p.add_argument('--combine', choices=['sum', 'worst'],
                   help='combine scenario costs by weighted sum (default) or worst case')
    p.add_argument('--held-out', metavar='FILE|default|none',
                   help='scenarios scored after the tune (default: the held-out set)')
    p.add_argument('--threads', type=int, default=1, metavar='N',
                   help='threads the candidates are spread over (default 1; 0: the '
                        'serial closed-loop kernel, the same results)')
    p.add_argument('--json', action='store_true', help='print one JSON object')


def _fail(msg: str) -> int:
    print(f'pmsm tune: {msg}', file=sys.stderr)
    return 2


def _yaml_params(path: Path) -> dict:
    import yaml
    from pmsm_acs_tuner.tuner import flatten_parameters

    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f'cannot read {path}: {exc}') from None
    if not isinstance(doc, dict):
        raise ValueError(f'{path}: not a parameter file')
    for key, node in doc.items():
        if str(key).split('/')[-1] in ('acs_tuner', '*', '**') and isinstance(node, dict):
            params = node.get('ros__parameters')
            if isinstance(params, dict):
                return flatten_parameters(params)
    raise ValueError(f'{path}: no "acs_tuner: ros__parameters:" section')


def _parse_value(text: str):
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _collect(args) -> dict:
    from pmsm_acs_tuner.tuner import paper_encoding, parameter_defaults

    known = parameter_defaults()
    vals: dict = {}
    if args.params_file is not None:
        vals.update({k: v for k, v in _yaml_params(args.params_file).items() if k in known})
    for item in args.set:
        name, sep, value = item.partition('=')
        if not sep:
            raise ValueError(f'--set needs NAME=VALUE, got {item!r}')
        if name not in known:
            raise ValueError(f'--set: unknown parameter {name!r}')
        vals[name] = _parse_value(value)
    if args.num is not None or args.den is not None:
        if args.num is None or args.den is None:
            raise ValueError('give both --num and --den')
        if args.model is not None:
            raise ValueError('give --num/--den or --model, not both')
        vals['model.num'] = list(args.num)
        vals['model.den'] = list(args.den)
    elif 'model.num' not in vals or not any(vals.get('model.den', [0.0])):
        vals['model.num'] = [x * args.speed_per_volt for x in DRIVE.model.num]
        vals['model.den'] = list(DRIVE.model.den)
    for opt, name in (('target', 'target'), ('seed', 'acs.seed'), ('ants', 'acs.ants'),
                      ('iterations', 'acs.iterations'), ('horizon', 'loop.horizon'),
                      ('cost', 'cost.kind'), ('scenarios', 'scenarios.set'),
                      ('combine', 'scenarios.combine'), ('held_out', 'scenarios.held_out')):
        v = getattr(args, opt)
        if v is not None:
            vals[name] = v
    if args.paper_encoding:
        target = vals.get('target', controllers.DEFAULT)
        if controllers.get(target).gains != ('kp', 'ki', 'kd'):
            raise ValueError(f'--paper-encoding is for the three PID gains, not target '
                             f'{target}')
        enc = paper_encoding(args.speed_per_volt)
        vals['encoding.points'] = list(enc.points)
        vals['encoding.scales'] = list(enc.scales)
    if args.model == 'physical-small-signal':
        # the drive's own speed loop takes the load up: none of it at the command
        # (pmsm_common.drive.LOAD_PATHS), unless said otherwise
        vals.setdefault('loop.volts_per_newton_metre', 0.0)
    return vals


class _Bar:
    """A one-line progress bar on stderr (only on a terminal)."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.on = sys.stderr.isatty()

    def __call__(self, e: dict) -> None:
        if not self.on:
            return
        n = 30
        k = int(n * e['iteration'] / self.total)
        sys.stderr.write(f'\r[{"#" * k}{"." * (n - k)}] {e["iteration"]}/{self.total} '
                         f'best cost {e["best_cost"]:.6g}   ')
        sys.stderr.flush()

    def close(self) -> None:
        if self.on:
            sys.stderr.write('\n')


def _fmt_metrics(m: dict) -> str:
    def f(v, unit, scale=1.0):
        return 'not reached' if v is None else f'{v * scale:.4g} {unit}'

    return (f'rise {f(m["rise_time"], "ms", 1e3)}, overshoot {f(m["overshoot_percent"], "%")}'
            f', settling {f(m["settling_time"], "ms", 1e3)}, steady-state error '
            f'{f(m["steady_state_error"], "rad/s")}, IAE {f(m["iae"], "rad")}')


def _fmt_margins(m: dict) -> str:
    def f(v, unit):
        return 'inf' if v is None else f'{v:.3g} {unit}'

    return (f'at {m["rate_hz"]:g} Hz with {m["io_delay"] * 1e3:g} ms I/O delay: gain margin '
            f'{f(m["gain_margin_db"], "dB")}, phase margin {f(m["phase_margin_deg"], "deg")}, '
            f'modulus margin {m["modulus_margin"]:.3g}, max |pole| '
            f'{m["max_pole_magnitude"]:.4f} ({"stable" if m["stable"] else "UNSTABLE"})')


def _model(args):
    """The state-space model of ``--model`` in topic units (None: ``num/den``)."""
    if args.physical_drive is not None and args.model != 'physical-small-signal':
        raise ValueError('--physical-drive is for --model physical-small-signal')
    if args.model is None:
        return None
    from pmsm_daq_bridge.physical import load_physical_drive, small_signal_ss

    drive = load_physical_drive(args.physical_drive)
    return small_signal_ss(drive).scaled(args.speed_per_volt)


def run_tune(args) -> int:
    from pmsm_acs_tuner.tuner import TuneError, json_safe, tuner_from_parameters

    try:
        vals = _collect(args)
        if args.threads < 0:
            raise ValueError(f'--threads must be >= 0, got {args.threads}')
        tuner = tuner_from_parameters(vals, model=_model(args), threads=args.threads)
    except ValueError as exc:
        return _fail(str(exc))
    names = tuner.gain_names
    if args.evaluate is not None:
        g = list(args.evaluate)
        has_b = tuner.spec.tune_setpoint_weight             # b the last of the names
        if has_b and len(g) == len(names) - 1:
            g.append(tuner.spec.setpoint_weight)        # b not given: loop.setpoint_weight
        if len(g) != len(names):
            return _fail(f'--evaluate needs {len(names)} gains ({",".join(names)})'
                         + ('; b may be left out (loop.setpoint_weight)' if has_b else ''))
        if has_b and not 0.0 <= g[-1] <= 1.0:
            return _fail(f'--evaluate: the setpoint weight b must be in [0, 1], got {g[-1]}')
        if args.paper_units:
            g = [x / args.speed_per_volt if i < 3 else x for i, x in enumerate(g)]
        if any(not math.isfinite(x) or x < 0 for x in g):
            return _fail('--evaluate gains must be finite and >= 0')
        s = tuner.summary([g])
        s['model'] = tuner.loop.model_summary()
        if args.json:
            print(json.dumps(json_safe(s)))
        else:
            gains = ', '.join(f'{k}={v:.6g}' for k, v in s['gains'].items())
            print(f'gains (topic units): {gains}')
            print(f'loop: {"settled" if s["scored"] else "NOT settled (unstable or limit cycle)"}'
                  f', cost {s["cost"]:.6g}')
            print(f'metrics: {_fmt_metrics(s["metrics"])}')
            if 'linear_spectral_radius' in s:
                rho = s['linear_spectral_radius']
                print(f'unsaturated linear loop: spectral radius {rho:.6g} '
                      f'({"stable" if rho < 1 else "UNSTABLE"})')
            print(f'margins {_fmt_margins(s["margins"])}')
        return 0 if s['scored'] else 1
    bar = _Bar(tuner.acs.iterations)
    refused = None
    try:
        res = tuner.tune(progress=bar)
    except TuneError as exc:
        refused = exc
    finally:
        bar.close()
    if refused is not None:
        if args.json:
            print(json.dumps(json_safe({'refused': True, 'reason': str(refused),
                                        **refused.details})))
        return _fail(str(refused))
    out = res.to_dict()
    from pmsm_acs_tuner.last_tune import record_last_tune

    try:
        where = record_last_tune(res.gains, res.cost, tuner.target, 'pmsm tune',
                                 tuner.loop.model_summary(), margins=res.margins)
        print(f'pmsm tune: recorded as the last tune in {where}', file=sys.stderr)
    except OSError as exc:
        print(f'pmsm tune: last tune not recorded: {exc}', file=sys.stderr)
    if args.json:
        print(json.dumps(out))
        return 0
    gains = ', '.join(f'{k}={v:.6g}' for k, v in res.gains.items())
    print(f'gains (topic units): {gains}')
    print(f'cost ({tuner.cost_spec.kind}): {res.cost:.6g}   J1 (eq. 4): '
          f'{"undefined (denominator <= 0)" if out["j1"] is None else format(out["j1"], ".6g")}')
    print(f'metrics: {_fmt_metrics(out["metrics"])}')
    print(f'margins {_fmt_margins(res.margins)}'
          f'{"" if res.margins.get("meets_requirement", True) else " (BELOW the required)"}')
    for title, rep in (('scenarios', out.get('scenarios')), ('held out', out.get('held_out'))):
        if rep:
            print(f'{title} ({rep["set"]}, {rep["combine"]}): cost {rep["cost"]:.6g}'
                  + (f', tuned/held-out cost ratio {rep["cost_ratio"]:.4g}'
                     if rep.get('cost_ratio') is not None else ''))
            for name, m in rep['scenarios'].items():
                print(f'  {name}: cost {m["cost"]:.4g}, {_fmt_metrics(m)}'
                      + (f', peak deviation {m["peak_deviation_percent"]:.3g} %, recovery '
                         f'{m["recovery_time"] * 1e3:.4g} ms'
                         if m.get('recovery_time') is not None else ''))
    print(f'{res.evaluations} evaluations in {res.iterations} iterations, '
          f'{res.seconds:.3f} s{" (stopped early)" if res.stopped_early else ""}')
    return 0


add_arguments = add_tune_arguments
run = run_tune
