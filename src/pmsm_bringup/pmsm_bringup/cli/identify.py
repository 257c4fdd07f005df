"""``pmsm identify --bag DIR``: identify the drive model offline from a recorded bag.

The bag's ``voltage_command`` (std_msgs/Float64, V) and ``speed`` (sensor_msgs/JointState,
``velocity[0]`` rad/s) are read with rosbags, each speed sample is paired with the command
that answered it: by index when the bag comes from a lockstep plant (a ``/clock`` topic or
sim-time stamps, one answer per sample: :func:`pmsm_bags.series.lockstep_align`), otherwise by a
zero-order hold on the recorder's log times (:func:`pmsm_bags.series.hold_align`),
the period is the median difference of the speed stamps, and every structure is fitted by
output-error NLS (:mod:`pmsm_identification.nls`) at each input delay ``0..--max-delay``
samples (default 5; the delay chosen by the parsimony rule). The record is assumed to start
at rest under its first command (``--start`` skips a lead-in).

The estimation input must fit the bag's rate: the band holding 99 % of its energy
(:func:`pmsm_identification.excitation.input_band`, in the JSON as ``input_band_hz``) above
0.4 of the sample rate is refused (exit 2: the chirp was too fast for the rate), above 0.25
it gets a warning on stderr (:func:`pmsm_identification.excitation.band_limit`).

Validation: each ``--validate BAG`` is a fresh record; without any, the last
``--val-fraction`` of the record is held out (the fit uses the head only; the models are
simulated over the whole record and scored on the tail). The choice uses the parsimony rule
of :mod:`pmsm_identification.validation`.

Output: a table, or with ``--json`` one JSON object ``{"best", "explanation", "ts",
"speed_per_volt", "models": [{"name", "num", "den", "num_std", "den_std", "paper": {...},
"fit_percent": {...}, "sae": {...}, ...}]}``; ``--out FILE`` writes the model YAML,
``--figures DIR`` the PNG figures. Exit codes: 0 ok, 2 bad input (bag missing, truncated,
lacking the topics, too little data or excitation, an input band beyond 0.4 of the rate), one
line on stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
from pmsm_bags.series import BagReadError, align, bag_topics, read_series
from pmsm_common.drive import DRIVE

from .args import add_profile_argument, comma_list


def add_identify_arguments(parser: argparse.ArgumentParser) -> None:
    add_profile_argument(parser)
    parser.add_argument('--bag', required=True, help='rosbag2 directory with the chirp run')
    parser.add_argument('--input-topic', default='/pmsm/voltage_command',
                        help='command topic, std_msgs/Float64 [V]')
    parser.add_argument('--output-topic', default='/pmsm/speed',
                        help='speed topic, sensor_msgs/JointState (velocity[0], rad/s)')
    parser.add_argument('--validate', action='append', default=[], metavar='BAG',
                        help='a fresh validation bag (repeatable)')
    parser.add_argument('--val-fraction', type=float, default=0.3,
                        help='held-out tail of the record when no --validate (default 0.3)')
    parser.add_argument('--start', type=float, default=0.0,
                        help='skip this many seconds at the start of each record')
    parser.add_argument('--end', type=float, default=math.inf,
                        help='ignore samples after this many seconds')
    from pmsm_identification import families

    parser.add_argument('--structures', type=comma_list(str, what='structures'),
                        default=list(families.DEFAULT), metavar='LIST',
                        help=f'structures to fit (default {",".join(families.DEFAULT)}): '
                        f'families {", ".join(families.names())}, a suffix dN adds N samples '
                        'of input delay (p2d1, p2z1d1.5)')
    from pmsm_identification.nls import DEFAULT_MAX_DELAY

    parser.add_argument('--max-delay', type=int, default=DEFAULT_MAX_DELAY,
                        help='search input delays 0..N samples, chosen by the parsimony rule '
                             f'(default {DEFAULT_MAX_DELAY}; 0: none)')
    parser.add_argument('--tol', type=float, default=0.5,
                        help='parsimony margin, fit percentage points (default 0.5)')
    parser.add_argument('--speed-per-volt', type=float, default=DRIVE.speed_per_volt,
                        help="rad/s per speed volt for the paper units (default the drive "
                             "profile's, 10 pi)")
    parser.add_argument('--min-samples', type=int, default=200)
    parser.add_argument('--no-frf', action='store_true',
                        help='choose by the time records alone (no measured frequency '
                             'response)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--out', help='write the model YAML here')
    parser.add_argument('--figures', metavar='DIR', help='write the PNG figures here')


def _fail(text: str) -> int:
    print(f'pmsm identify: {text}', file=sys.stderr)
    return 2


def _record(bag: str, args) -> tuple[np.ndarray, np.ndarray, float, str]:
    series = read_series(bag, [args.input_topic, args.output_topic])
    clock = '/clock' in bag_topics(bag)
    u, y, stamp, method = align(series[args.input_topic], series[args.output_topic],
                                clock=clock)
    d = np.diff(stamp)
    d = d[d > 0]
    if d.size == 0:
        raise BagReadError(f'bag {bag}: the speed stamps do not advance')
    ts = float(np.median(d))
    t = stamp - stamp[0]
    keep = (t >= args.start - 1e-12) & (t <= args.end)
    return u[keep], y[keep], ts, method


def _warn(text: str) -> None:
    print(f'pmsm identify: warning: {text}', file=sys.stderr)


def run_identify(args: argparse.Namespace) -> int:
    from pmsm_identification import excitation, frequency, modelio, nls, validation

    if args.max_delay < 0:
        return _fail(f'--max-delay must be >= 0 samples, got {args.max_delay}')
    if not (math.isfinite(args.speed_per_volt) and args.speed_per_volt > 0):
        return _fail(f'--speed-per-volt must be positive, got {args.speed_per_volt}')
    if not 0.0 < args.val_fraction < 1.0:
        return _fail(f'--val-fraction must be in (0, 1), got {args.val_fraction}')
    try:
        structures = [nls.parse_structure(s) for s in args.structures]
    except ValueError as e:
        return _fail(str(e))
    if not structures:
        return _fail('--structures is empty')
    try:
        u, y, ts, pairing = _record(args.bag, args)
        records = {}
        for i, vb in enumerate(args.validate):
            uv, yv, tsv, _ = _record(vb, args)
            if abs(tsv - ts) > 1e-3 * ts:
                return _fail(f'validation bag {vb}: period {tsv:g} s differs from {ts:g} s')
            records[f'validation{i + 1}' if len(args.validate) > 1 else 'validation'] = (uv, yv)
        if records:
            ue, ye = u, y
        else:
            n_est = int(round(u.size * (1.0 - args.val_fraction)))
            ue, ye = u[:n_est], y[:n_est]
            records['holdout'] = (u, y, n_est)
        band = excitation.input_band(ue, ts)
        warning = excitation.band_limit(band, 1.0 / ts, 'the estimation input\'s band '
                                        '(99 % of its energy)')
        if warning:
            _warn(warning)
        # the measured frequency response of the whole record (the hold-out too: it is not a
        # fit, and every sample averages)
        nls.check_data(ue, ye, min_samples=args.min_samples, what='estimation data')
        frf = None if args.no_frf else frequency.estimate_frf(u, y, ts)
        result = validation.identify(ue, ye, ts, records, structures=structures,
                                     max_delay=args.max_delay, tol=args.tol,
                                     min_samples=args.min_samples, frf=frf)
    except (BagReadError, ValueError) as e:
        return _fail(str(e))
    summ = modelio.summary(result, args.speed_per_volt)
    summ['input_band_hz'] = band
    summ['bag'] = str(args.bag)
    summ['samples'] = int(u.size)
    summ['pairing'] = pairing
    try:
        if args.out:
            modelio.save_model(args.out, summ)
        if args.figures:
            from pmsm_identification import figures

            recs = {k: v for k, v in records.items()}
            figures.write_figures(result, (ue, ye), recs, args.figures)
    except OSError as e:
        return _fail(f'cannot write output: {e}')
    if args.json:
        print(json.dumps(summ, indent=1))
        return 0
    print(f'{u.size} samples at Ts = {ts:.6g} s from {args.bag} (paired by {pairing})')
    print(f'{"model":<8} {"mean fit %":>10}  num / den (rad/s per V)')
    for m in summ['models']:
        mf = m['mean_fit_percent']
        print(f'{m["name"]:<8} {mf:>10.2f}  {m["num"]} / {m["den"]}')
    best = next(m for m in summ['models'] if m['name'] == summ['best'])
    print(f'paper units (speed V per V): {best["paper"]["num"]} / {best["paper"]["den"]}')
    d = best['delay_samples']
    print(f'input delay: {d:.4g} samples ({d * ts * 1e3:.4g} ms)')
    meas = summ.get('measurement')
    if meas:
        b = meas['band']
        print('trusted band: ' + ('none' if not b else f'{b[0]:.4g}..{b[1]:.4g} rad/s') +
              f'; implied delay {meas["implied_delay_s"] * 1e3:.4g} ms')
    print(summ['explanation'])
    return 0
