"""Two hosts: plant on one, controller on the other, over a veth pair; then the link cut.

The hosts are two network namespaces made inside this test's own private namespace by
``test/two_hosts_driver.py`` (run under ``unshare -m`` with a tmpfs on /run; see its
docstring). DDS discovery runs over the veth with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``
(set inside the namespaces only) and UDP only, as between two machines.

Asserted:

* the closed-loop step (0 -> 20 rad/s, default pid gains) with the lockstep plant, the
  project's protocol for the paper's tests: across the link the trace equals the one-host
  trace sample for sample up to float rounding (1e-9 V; every sample both probes saw, at
  least 80 % of 2000), so the step
  metrics agree within 1 %; no lockstep hold timeout on either run;
* then the plant restarted with the wall clock (200 Hz, low CPU on a shared 2-core machine);
* veth down mid-run: the plant's watchdog applies 0 V (within command_timeout + 0.3 s) and
  holds it, the controller flags stale and outputs 0 V (within stale_timeout + 0.3 s);
* veth up: commands return, stale clears, the speed returns to the reference.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.graph, pytest.mark.slow]

DRIVER = Path(__file__).resolve().parent / 'two_hosts_driver.py'
REF = 20.0
RATE = 200.0        # Hz, the driver's wall-clock loop rate
STEP_N = 2000       # samples of the lockstep step compared
COMMAND_TIMEOUT = STALE_TIMEOUT = 0.1
SLOP = 0.3          # s: discovery-free but loaded-machine delivery and scheduling


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    import os

    if os.environ.get('PMSM_IN_NETNS') != '1':
        pytest.exit('ROS tests must run inside scripts/isolated (use `make test`)', returncode=3)
    if shutil.which('ip') is None or shutil.which('unshare') is None:
        pytest.skip('needs iproute2 and util-linux unshare')
    out = tmp_path_factory.mktemp('two_hosts') / 'result.json'
    p = subprocess.run(['unshare', '-m', '--propagation', 'private', sys.executable,
                        str(DRIVER), str(out)], capture_output=True, text=True, timeout=240)
    assert p.returncode == 0 and out.exists(), p.stdout[-2000:] + p.stderr[-2000:]
    r = json.loads(out.read_text())
    assert 'error' not in r, r.get('error', '') + '\n' + '\n'.join(
        f'--- {k}\n{v[-800:]}' for k, v in r.get('two', r.get('single', {})).get('logs',
                                                                                 {}).items())
    return r


def _state(run) -> np.ndarray:
    """(t_rx, stamp, reference, speed, u, stale) rows of the controller's ~/state."""
    return np.array([r[1:] for r in run['controller_side'] if r[0] == 'state'], float)


def _applied(run) -> np.ndarray:
    return np.array([r[1:] for r in run['plant_side'] if r[0] == 'applied'], float)


def _lockstep_trace(run) -> dict[int, tuple[float, float]]:
    """Sample index after the step -> (speed, u), from the controller's state rows.

    Rows are keyed by their sample stamp (sim time in lockstep); the first row of a stamp is
    the sample's own (later ones are published on reference messages).
    """
    seen: dict[float, tuple] = {}
    for r in run['controller_side']:
        if r[0] == 'state' and r[2] not in seen:
            seen[r[2]] = (r[3], r[4], r[5])       # reference, speed, u
    stamps = sorted(seen)
    t0 = next(t for t in stamps if seen[t][0] == REF)
    return {int(round((t - t0) * 1e3)): seen[t][1:] for t in stamps
            if t >= t0 and round((t - t0) * 1e3) < STEP_N}


def _metrics(trace: dict) -> dict:
    from pmsm_acs_tuner.metrics import step_metrics

    k = np.array(sorted(trace))
    y = np.interp(np.arange(STEP_N), k, [trace[i][0] for i in k])
    m = step_metrics(y, REF, 1e-3, y0=float(y[0]), band=0.05)
    return {n: float(getattr(m, n)[0]) for n in ('rise_time', 'overshoot_percent',
                                                 'settling_time', 'steady_state_error', 'iae')}


def test_lockstep_step_across_the_link_equals_one_host(runs):
    for name in ('single', 'two'):
        log = runs[name]['events']['lockstep_plant_log']
        assert 'holds=0' in log, log[-600:]      # no answer was ever overtaken
    one, two = _lockstep_trace(runs['single']), _lockstep_trace(runs['two'])
    common = sorted(set(one) & set(two))
    assert len(common) >= 0.8 * STEP_N, (len(one), len(two), len(common))
    # dt comes from stamp differences, whose float rounding depends on the absolute sample
    # time at which the step happened: equal up to that (1e-9 V, 1e-6 rad/s)
    diff = [k for k in common if abs(one[k][0] - two[k][0]) > 1e-6
            or abs(one[k][1] - two[k][1]) > 1e-9]
    assert not diff, [(k, one[k], two[k]) for k in diff[:5]]
    m1, m2 = _metrics(one), _metrics(two)
    assert np.isfinite(list(m1.values())).all(), m1
    for n in m1:
        assert m2[n] == pytest.approx(m1[n], rel=0.01, abs=1e-3), (n, m1[n], m2[n])
    print('lockstep step, one host vs two:', m1, m2)


def test_link_cut_both_sides_safe_then_recover(runs):
    run = runs['two']
    ev = run['events']
    assert ev['discovered'] and ev['recovered'], ev
    t_down, t_up = ev['t_down'], ev['t_up']
    a = _applied(run)
    # the watchdog's own log line (the loop may command 0 V by itself, so a 0 V sample alone
    # does not show the watchdog)
    hits = [float(m[1]) - ev['wall_offset'] for m in re.finditer(
        r'\[WARN\] \[(\d+\.\d+)\] \[[^\]]+\]: no valid voltage_command', run['logs']['sim_plant'])]
    t_wd = next((t for t in hits if t > t_down), None)
    assert t_wd is not None, run['logs']['sim_plant'][-1500:]
    assert t_wd - t_down <= COMMAND_TIMEOUT + SLOP, t_wd - t_down
    held = a[(a[:, 0] > t_wd + 0.05) & (a[:, 0] < t_up)]
    assert held.size and (held[:, 1] == 0.0).all(), 'the plant left 0 V while cut off'
    s = _state(run)
    stale = s[(s[:, 0] > t_down) & (s[:, 5] == 1.0)]
    assert stale.size, 'the controller never flagged stale'
    assert stale[0, 0] - t_down <= STALE_TIMEOUT + SLOP, stale[0, 0] - t_down
    assert stale[0, 4] == 0.0
    # back: commands are applied again, stale clears, the speed returns to the reference
    back = a[(a[:, 0] > t_up) & (a[:, 1] > 0.0)]
    assert back.size, 'no command applied after the link came back'
    assert (a[:, 1] >= 0.0).all() and (a[:, 1] <= 5.0).all()
    s_up = s[s[:, 0] > t_up]
    assert s_up.size and (s_up[:, 5] == 0.0).any(), 'stale never cleared'
    # the speed is back at the reference: 40 consecutive samples (0.2 s) within 20 %
    near = np.abs(s_up[:, 3] - REF) < 0.2 * REF
    run_len = np.convolve(near.astype(int), np.ones(40, int), 'valid')
    assert run_len.size and run_len.max() == 40, 'the speed never came back to the reference'
    print(f'cut: 0 V after {t_wd - t_down:.3f} s, stale after {stale[0, 0] - t_down:.3f} s; '
          f'commands back {back[0, 0] - t_up:.3f} s after the link')
