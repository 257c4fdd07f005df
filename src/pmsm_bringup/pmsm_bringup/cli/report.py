"""``pmsm report RUN_DIR`` (write the report of a run folder) and ``pmsm margins``.

::

    pmsm report runs/<run>            # report.md + figures/ from what the run recorded
    pmsm margins --gains KP,KI,KD [--paper] [--num B,... --den A,...] [--rate HZ]
                 [--io-delay S] [--profile NAME|PATH] [--json]

``pmsm margins`` analyses the discrete PID loop as the controller implements it
(:func:`pmsm_acs_tuner.margins.pid_loop_analysis`, the tuner's own check) on a model
(default: the drive profile's nominal model, the paper's Table 1, in rad/s per V with its
speed_per_volt = 10 pi), at the profile's loop rate with its I/O delay (``--rate``,
``--io-delay`` override them), and the ideal continuous PID on the same model: gain, phase and
modulus margins, the largest closed-loop pole, the ultimate gain of the sampled, delayed plant.
``--paper`` takes the paper's Table 2 gains (60, 20, 3, in its volt-per-volt units) and shows
that they are unstable when sampled at 1 kHz although the continuous loop is stable.
Exit codes: 0 done (for margins: the loop is stable), 1 the loop is unstable, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from pmsm_common.drive import DRIVE

from .args import add_profile_argument, comma_list

__all__ = ['add_report_arguments', 'run_report', 'add_margins_arguments', 'run_margins']

SPV = DRIVE.speed_per_volt


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('run', type=Path, help='run folder (runs/<UTC time>)')
    p.add_argument('--no-timeopt', action='store_true', help='skip the LP time-optimal bound')


def run_report(args: argparse.Namespace) -> int:
    from ..experiments.report import write_report

    if not args.run.is_dir():
        print(f'pmsm report: {args.run}: no such run folder', file=sys.stderr)
        return 2
    try:
        path = write_report(args.run, timeopt=not args.no_timeopt)
    except (OSError, ValueError, KeyError) as exc:
        print(f'pmsm report: {args.run}: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 2
    print(path)
    return 0


def _num(v) -> str:
    return 'inf' if v is None else f'{v:.3g}'


def add_margins_arguments(p: argparse.ArgumentParser) -> None:
    add_profile_argument(p)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--gains', metavar='KP,KI,KD',
                   type=comma_list(float, length=3, minimum=0.0, what='gains KP,KI,KD'),
                   help='gains in the controller units (V per rad/s, V per rad, V s^2 per rad)')
    g.add_argument('--paper', action='store_true',
                   help="the paper's Table 2 gains 60, 20, 3 (V per V of speed signal)")
    p.add_argument('--num', type=comma_list(float), metavar='B,...',
                   help="model numerator [rad/s per V] (default the drive profile's "
                   'model x speed_per_volt)')
    p.add_argument('--den', type=comma_list(float), metavar='A,...',
                   help="model denominator (default the drive profile's)")
    p.add_argument('--rate', type=float, default=DRIVE.rate_hz,
                   help=f"loop rate [Hz] (default the drive profile's, {DRIVE.rate_hz:g})")
    p.add_argument('--io-delay', type=float, default=DRIVE.timing.io_delay_s, metavar='S',
                   help='I/O delay from the speed sample to the command at the drive [s] '
                        f"(default the drive profile's, {DRIVE.timing.io_delay_s:g})")
    from pmsm_controller.law import DEFAULTS
    tf = DEFAULTS['d_filter_tau']
    p.add_argument('--d-filter-tau', type=float, default=tf,
                   help=f"derivative filter time constant [s] (default the law's, {tf:g}; "
                        '0 = none)')
    p.add_argument('--json', action='store_true')


def run_margins(args: argparse.Namespace) -> int:
    import numpy as np

    from ..experiments.report import TABLE2, continuous_poles, loop_analysis

    try:
        num = args.num or DRIVE.model_rad()[0]
        den = args.den or list(DRIVE.model.den)
        if args.paper:
            kp, ki, kd = (TABLE2[k] / SPV for k in ('kp', 'ki', 'kd'))
        else:
            kp, ki, kd = args.gains
        if not (math.isfinite(args.rate) and args.rate > 0):
            raise ValueError('--rate must be > 0 [Hz]')
        if not (args.d_filter_tau >= 0):
            raise ValueError('--d-filter-tau must be >= 0 [s]')
        if not (math.isfinite(args.io_delay) and args.io_delay >= 0):
            raise ValueError('--io-delay must be >= 0 [s]')
        la = loop_analysis(num, den, kp, ki, kd, 1.0 / args.rate, args.d_filter_tau,
                           args.io_delay)
        cp = continuous_poles(num, den, kp, ki, kd)
    except (ValueError, TypeError, np.linalg.LinAlgError) as exc:
        print(f'pmsm margins: {exc}', file=sys.stderr)
        return 2
    out = {**la, 'profile': DRIVE.name, 'num': num, 'den': den,
           'continuous_poles': [[float(p.real), float(p.imag)] for p in cp],
           'continuous_stable': bool(np.all(cp.real < 0))}
    if args.json:
        print(json.dumps(out))
    else:
        print(f'gains kp={kp:.6g} ki={ki:.6g} kd={kd:.6g} (paper units x{SPV:.5g}: '
              f'{kp * SPV:.4g}, {ki * SPV:.4g}, {kd * SPV:.4g}); plant {num} / {den}')
        print(f'continuous PID loop: closed-loop poles {np.round(cp, 3).tolist()} -> '
              f'{"stable" if out["continuous_stable"] else "UNSTABLE"}')
        print(f'discrete at {args.rate:g} Hz with {args.io_delay * 1e3:g} ms I/O delay '
              f'(profile {DRIVE.name}, Tf = {args.d_filter_tau:g} s): max |pole| = '
              f'{la["max_pole_magnitude"]:.4f} -> {"stable" if la["stable"] else "UNSTABLE"}; '
              f'gain margin {_num(la["gain_margin_db"])} dB, phase margin '
              f'{_num(la["phase_margin_deg"])} deg, modulus margin '
              f'{_num(la["modulus_margin"])}; ultimate gain {_num(la["ultimate_gain"])}')
    return 0 if la['stable'] else 1
