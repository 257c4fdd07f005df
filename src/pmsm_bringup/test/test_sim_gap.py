"""The offline experiment of the sim-to-model gap: it is the lockstep graph run, bit for bit
(the reference bags), and the gap file and its report section from a run folder."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pmsm_bringup.experiments import make_experiment, read_trace
from pmsm_bringup.experiments.report.comparisons import sim_gap_markdown
from pmsm_bringup.experiments.sim_gap import compute_gap, simulate_experiment
from pmsm_daq_bridge.plant import Plant

ROOT = Path(__file__).resolve().parents[3]
BAGS = ROOT / 'bags'
MANIFEST = json.loads((BAGS / 'manifest.json').read_text()) if (BAGS / 'manifest.json').exists() \
    else {'bags': {}}
EXPERIMENTS = sorted(n for n, b in MANIFEST['bags'].items() if b['kind'] == 'experiment')
SPV = 10 * math.pi


@pytest.mark.parametrize('name', EXPERIMENTS)
def test_offline_experiment_is_the_recorded_lockstep_run(name):
    """The reference bags were recorded on the lockstep graph with sim_plant's Table 1 model:
    the offline law-and-plant loop gives the same speed samples, bit for bit."""
    b = MANIFEST['bags'][name]
    t, y, u = simulate_experiment(make_experiment(b['test'], SPV), Plant(ts=1e-3),
                                  b['controller'])
    trace = read_trace(BAGS / name)
    assert y.size == trace.speed.size == 3000
    np.testing.assert_array_equal(y, trace.speed)
    assert np.all((u >= 0.0) & (u <= 5.0))


def test_gap_file_and_report_section(tmp_path):
    """A run folder with an identification answer and one result: the gap file holds both
    sides and the section tabulates them."""
    b = MANIFEST['bags']['test1_pid'] if 'test1_pid' in MANIFEST['bags'] else None
    if b is None:
        pytest.skip('no reference bags')
    ident = MANIFEST['bags']['identification_chirp']['model']
    (tmp_path / 'identify.json').write_text(json.dumps(ident))
    res_dir = tmp_path / 'experiments' / 'test1_pid'
    res_dir.mkdir(parents=True)
    gains = {k: v for k, v in b['controller'].items() if k != 'mode'}
    (res_dir / 'result.json').write_text(json.dumps({
        'name': 'test1_pid', 'test': 1, 'controller': 'pid', 'gains': gains,
        'metrics': b['metrics']}))
    gap = compute_gap(tmp_path, SPV, plant='lti')     # a Table 1 bag: its load path
    assert json.loads((tmp_path / 'sim_gap.json').read_text()) == gap
    row = gap['tests']['1']['pid']
    assert row['physical'] == b['metrics']
    # the identified model is Table 1 to 0.01 %: the same settling to a sample
    assert row['identified']['settling_time'] == pytest.approx(
        b['metrics']['settling_time'], abs=2e-3)
    assert gap['identified_fit_percent'] == ident['mean_fit_percent'][ident['best']]
    lines = []
    sim_gap_markdown(lines.append, gap)
    text = '\n'.join(lines)
    assert '## 6. Sim-to-model gap' in text and '| 1 | pid |' in text
