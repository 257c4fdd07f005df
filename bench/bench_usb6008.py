"""The paper's rig at the rate it really runs: the main job at the usb6008 drive profile beside
the same job at fast_daq (1 kHz), and a wall-clock soak at the usb6008 rate.

1. ``pmsm demo --profile usb6008 --compare fast_daq`` (lockstep: the figures are those of the
   simulated drive with the profile's timing model, the same on every machine): identify,
   tune and run Tests 1-3 at 100 Hz with the 2 ms +- 1 ms I/O delay, then the same at 1 kHz.
   Figures ``usb6008_test{1,2,3}_settling_ms_{pid,fstpid}`` and
   ``fast_daq_test{1,2,3}_settling_ms_{pid,fstpid}`` (``fstpid``: FSTOPID with its ACS-tuned
   Ke, Kde), from each experiment's ``result.json``; a test that never settles is ``None``.
   The time-optimal bounds and margins are in the run's report (section 6).
2. The soak of ``bench_soak`` (sim_plant on the wall clock, the controller, the recorder on),
   every process on the usb6008 profile (``PMSM_PROFILE``): ``PMSM_USB6008_SOAK_S`` seconds
   (default 600), once with the default settings and once with the real-time settings
   (:data:`SOAK_SETTINGS`; figures suffixed ``_fifo``). ``usb6008_soak_periods_on_time_percent``:
   periods answered within their 10 ms window over the NOMINAL count of the plant's schedule
   (a skipped or late period is a miss; the note lists the missed windows, when and why: the
   plant's own account from its ``~/status``, or the answer late); ``usb6008_soak_lost_messages``.

``PMSM_USB6008_DEMO=0`` runs the soaks alone (the demo's figures are kept);
``PMSM_USB6008_SOAK=0`` the demo alone (the soaks' figures are kept).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from benchkit import VENV_BIN, load_note, main  # noqa: E402

PMSM = VENV_BIN / 'pmsm'
VARIANTS = {'pid': 'pid', 'fstpid': 'fstpid_acs'}


def _settling(run: Path, prefix: str, note: str) -> dict:
    out = {}
    for n in (1, 2, 3):
        for key, v in VARIANTS.items():
            res = json.loads((run / 'experiments' / f'test{n}_{v}' / 'result.json').read_text())
            st = res['metrics'].get('settling_time')
            out[f'{prefix}_test{n}_settling_ms_{key}'] = {
                'value': None if st is None else round(st * 1e3, 2), 'unit': 'ms',
                'note': note + ('' if st is not None else '; not settled within the test')}
    return out


def demo_figures(work: Path) -> dict:
    t0 = time.monotonic()
    p = subprocess.run([str(PMSM), 'demo', '--profile', 'usb6008', '--compare', 'fast_daq',
                        '--runs', str(work)], capture_output=True, text=True, timeout=3600)
    if p.returncode != 0:
        raise RuntimeError(f'pmsm demo exited {p.returncode}: {p.stderr[-2000:]}')
    run = Path(p.stdout.strip().splitlines()[-1])
    meta = json.loads((run / 'run.json').read_text())
    other = run / meta['compare']
    wall = time.monotonic() - t0
    note = (f'pmsm demo --profile usb6008 --compare fast_daq (lockstep, the simulated drive '
            f'with the profile\'s I/O delay model), both jobs {wall:.0f} s')
    return {**_settling(run, 'usb6008', note + '; 100 Hz, 2 ms +- 1 ms I/O delay'),
            **_settling(other, 'fast_daq', note + '; 1 kHz, no I/O delay')}


SOAK_SETTINGS = ('default', 'fifo')
"""The soak's two runs: the default settings, and every thread of the plant's and the
controller's process at SCHED_FIFO 70 with locked memory, the recorder at SCHED_FIFO 60."""


def soak_figures(work: Path, settings: str = 'default') -> dict:
    import threading

    import bench_soak
    from bench_plant import sleeper_on_time

    duration = float(os.environ.get('PMSM_USB6008_SOAK_S', '600'))
    before = os.environ.get('PMSM_PROFILE')
    os.environ['PMSM_PROFILE'] = 'usb6008'
    # the machine's own limit over the same minutes: a bare sleeper at 100 Hz, same policy
    bare: dict = {}
    th = threading.Thread(target=lambda: bare.update(
        sleeper_on_time(100.0, duration, fifo=settings == 'fifo')), daemon=True)
    th.start()
    try:
        r = bench_soak.soak(duration, work, rt=settings == 'fifo')
        th.join(duration + 60.0)
    finally:
        if before is None:
            os.environ.pop('PMSM_PROFILE', None)
        else:
            os.environ['PMSM_PROFILE'] = before
    f = r['final']
    plant = ', '.join(f'{k} {f.get(k, "?")}' for k in ('periods', 'on_time', 'late', 'overruns',
                                                       'skipped'))
    how = ('default settings' if settings == 'default' else
           'plant and controller with rt.policy fifo, rt.priority 70, rt.lock_memory true, '
           f'rt.threads process (the plant: {f.get("rt_threads", "?")} threads set), the '
           'recorder at SCHED_FIFO 60' + r['rec_rt'])
    where = (f'{r["t_run"]:.0f} s at 100 Hz (usb6008 profile) on the wall clock, recorder on, '
             f'{how}; {load_note()}')
    lost = int(max(r['lost_speed'], 0) + max(r['lost_cmd'], 0))
    tag = '' if settings == 'default' else f'_{settings}'
    return {
        f'usb6008_soak_periods_on_time_percent{tag}': {
            'value': round(100.0 * r['on_time'] / r['nominal'], 4) if r['nominal'] else None,
            'unit': '%',
            'note': f'periods answered within their 10 ms window over the nominal count '
                    f'({r["on_time"]} of {r["nominal"]}; a skipped or late period is a miss); '
                    f'the plant: {plant}; goal >= 99.99; {where}; '
                    + bench_soak.missed_note(r['missed'], float(f.get('period_s', 0.01)))},
        f'usb6008_soak_bare_sleeper_within_period_percent{tag}': {
            'value': (round(float(bare['within_period']), 4) if 'within_period' in bare
                      else None), 'unit': '%',
            'note': f'the machine\'s own limit over the same minutes: a bare Python process '
                    f'sleeping to absolute 10 ms deadlines (no ROS, no work; '
                    f'{"SCHED_FIFO 70" if bare.get("fifo") else "SCHED_OTHER"}), the share '
                    f'of its periods it woke within the period; worst '
                    f'{bare.get("worst_us", float("nan")):.0f} us'},
        f'usb6008_soak_lost_messages{tag}': {
            'value': lost, 'unit': 'msgs',
            'note': f'speed: plant published {r["published"]}, bag {r["n_speed"]}; commands: '
                    f'plant received {r["received"]}, bag {r["n_cmd"]}; goal 0; {where}'},
    }


DEMO = os.environ.get('PMSM_USB6008_DEMO', '1') != '0'
SOAK = os.environ.get('PMSM_USB6008_SOAK', '1') != '0'


def complete() -> bool:
    """False when ``PMSM_USB6008_DEMO=0`` or ``PMSM_USB6008_SOAK=0`` left figures out (they
    are kept)."""
    return DEMO and SOAK


def run() -> dict:
    with tempfile.TemporaryDirectory(prefix='pmsm_usb6008_') as tmp:
        figs = demo_figures(Path(tmp) / 'runs') if DEMO else {}
        for settings in SOAK_SETTINGS if SOAK else ():
            soak = Path(tmp) / f'soak_{settings}'
            soak.mkdir()
            figs.update(soak_figures(soak, settings))
    return figs


if __name__ == '__main__':
    main(run)
