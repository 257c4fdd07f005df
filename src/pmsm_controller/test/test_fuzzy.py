"""Fuzzy self-tuner: symmetric cases, exact centroid, numpy twin, rules-file refusals."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from pmsm_controller.fuzzy_numpy import fuzzy_multipliers_numpy
from pmsm_controller.rules import (
    INPUT_LABELS,
    OUTPUT_LABELS,
    RulesError,
    default_rules_path,
    load_rules,
    tables_from_dict,
)

from pmsm_controller import fuzzy

TABLES = load_rules()
DOC = yaml.safe_load(default_rules_path().read_text())
CENTRES = np.linspace(-1.0, 1.0, 7)


def test_default_rule_base_names_its_source_and_is_neutral_at_zero():
    assert 'Liu' in TABLES.source
    np.testing.assert_allclose(fuzzy.fuzzy_multipliers([0.0], [0.0], TABLES), [[1, 1, 1]],
                               atol=1e-15)


@pytest.mark.parametrize('i', range(7))
@pytest.mark.parametrize('j', range(7))
def test_at_set_centres_one_rule_fires_and_gives_its_triangle_centroid(i, j):
    m = fuzzy.fuzzy_multipliers([CENTRES[i]], [CENTRES[j]], TABLES)[0]
    for o in range(3):
        a, b, c = TABLES.out_mf[o, TABLES.rules[o, i, j]]
        assert m[o] == pytest.approx((a + b + c) / 3.0, abs=1e-12)


def _doc_with(table) -> dict:
    d = copy.deepcopy(DOC)
    d['universe'] = {'kp1': [0.0, 2.0], 'ki1': [0.0, 2.0], 'kd1': [0.0, 2.0]}
    d['rules'] = {k: [[OUTPUT_LABELS[v] for v in row] for row in table] for k in d['rules']}
    return d


def test_antisymmetric_table_gives_multipliers_symmetric_about_one():
    i, j = np.meshgrid(range(7), range(7), indexing='ij')
    tab = np.clip(i + j - 3, 0, 6)          # R[i, j] = 6 - R[6 - i, 6 - j]
    t = tables_from_dict(_doc_with(tab))
    rng = np.random.default_rng(1)
    e, de = rng.uniform(-1.2, 1.2, 500), rng.uniform(-1.2, 1.2, 500)
    m = fuzzy.fuzzy_multipliers(e, de, t)
    mm = fuzzy.fuzzy_multipliers(-e, -de, t)
    np.testing.assert_allclose(m + mm, 2.0, atol=1e-12)
    # Symmetric in (E, DE) since the table is: m(e, de) = m(de, e).
    np.testing.assert_allclose(fuzzy.fuzzy_multipliers(de, e, t), m, atol=1e-12)
    # Inputs beyond [-1, 1] are clipped.
    np.testing.assert_array_equal(fuzzy.fuzzy_multipliers([5.0], [-7.0], t),
                                  fuzzy.fuzzy_multipliers([1.0], [-1.0], t))


@pytest.mark.parametrize('seed', range(20))
def test_exact_centroid_matches_a_dense_grid_reference(seed):
    rng = np.random.default_rng(seed)
    lo = rng.uniform(0, 1)
    hi = lo + rng.uniform(0.5, 3)
    mf = fuzzy.uniform_sets(lo, hi)
    h = rng.uniform(0, 1, 7) * (rng.random(7) < 0.6)
    h[rng.integers(7)] = rng.uniform(0.05, 1)
    xs = np.empty(fuzzy.MAX_BREAKS)
    exact = fuzzy.centroid_exact(mf, h, lo, hi, xs)
    ref = fuzzy.centroid_dense(mf, h, lo, hi)
    assert abs(exact - ref) < 1e-6 * (hi - lo)
    assert fuzzy.is_partition(mf)
    assert abs(fuzzy.centroid_partition(mf, h, xs) - exact) < 1e-12 * (hi - lo)


def test_exact_centroid_with_irregular_overlapping_sets():
    # Sets that overlap more than their neighbours: edge-edge crossings inside clip levels.
    mf = np.array([[0.0, 0.2, 1.5], [0.1, 0.9, 1.2], [0.3, 1.0, 2.0], [1.1, 1.9, 2.0]])
    h = np.array([0.7, 0.35, 0.9, 0.2])
    xs = np.empty(fuzzy.MAX_BREAKS)
    exact = fuzzy.centroid_exact(mf, h, 0.0, 2.0, xs)
    assert not fuzzy.is_partition(mf)
    assert abs(exact - fuzzy.centroid_dense(mf, h, 0.0, 2.0)) < 1e-6 * 2.0
    # With the long scratch of make_scratch the edges live in it (no allocation): same bits.
    long = np.full(fuzzy.SCRATCH_BREAKS, np.nan)
    assert fuzzy.centroid_exact(mf, h, 0.0, 2.0, long) == exact


def test_numpy_twin_equals_the_kernel():
    rng = np.random.default_rng(5)
    e, de = rng.uniform(-1.5, 1.5, 2000), rng.uniform(-1.5, 1.5, 2000)
    np.testing.assert_allclose(fuzzy_multipliers_numpy(e, de, TABLES),
                               fuzzy.fuzzy_multipliers(e, de, TABLES), atol=1e-12)


def _write(tmp_path, doc) -> str:
    p = tmp_path / 'rules.yaml'
    p.write_text(yaml.safe_dump(doc) if not isinstance(doc, str) else doc)
    return str(p)


def test_refuses_unknown_label_with_row_and_column(tmp_path):
    d = copy.deepcopy(DOC)
    d['rules']['kd1'][2][4] = 'XL'
    with pytest.raises(RulesError, match=r"rules\.kd1 row 3 \(E=NS\) column 5 \(DE=PS\): "
                                         r"unknown label 'XL'"):
        load_rules(_write(tmp_path, d))


def test_refuses_wrong_shape(tmp_path):
    d = copy.deepcopy(DOC)
    d['rules']['ki1'][5].append('Z')
    with pytest.raises(RulesError, match=r'rules\.ki1 row 6 \(E=PM\): wrong shape: 8 columns'):
        load_rules(_write(tmp_path, d))
    d = copy.deepcopy(DOC)
    d['rules']['kp1'] = d['rules']['kp1'][:6]
    with pytest.raises(RulesError, match=r'rules\.kp1: wrong shape: 6 rows'):
        load_rules(_write(tmp_path, d))


@pytest.mark.parametrize('uni', [[2.0, 1.0], [0.0, float('nan')], [-1.0, 2.0], [0.0], 'x'])
def test_refuses_bad_universe(tmp_path, uni):
    d = copy.deepcopy(DOC)
    d['universe']['ki1'] = uni
    with pytest.raises(RulesError, match=r'universe\.ki1'):
        load_rules(_write(tmp_path, d))


def test_refuses_unreadable_or_non_yaml_files(tmp_path):
    with pytest.raises(RulesError, match='cannot read'):
        load_rules(tmp_path / 'missing.yaml')
    with pytest.raises(RulesError, match='not valid YAML'):
        load_rules(_write(tmp_path, 'rules: [unclosed'))
    d = copy.deepcopy(DOC)
    d['input_labels'] = list(reversed(INPUT_LABELS))
    with pytest.raises(RulesError, match='input_labels'):
        load_rules(_write(tmp_path, d))


@pytest.mark.parametrize('labels', [True, 7, {'NB': 1}])
def test_refuses_label_lists_that_are_not_lists(tmp_path, labels):
    d = copy.deepcopy(DOC)
    d['input_labels'] = labels
    with pytest.raises(RulesError, match='input_labels: must be'):
        load_rules(_write(tmp_path, d))


def test_refuses_a_file_that_is_not_utf8_naming_it(tmp_path):
    p = tmp_path / 'rules.yaml'
    p.write_bytes(b'source: \xff\xfe broken\n')
    with pytest.raises(RulesError, match=r'rules\.yaml: not a UTF-8 text file'):
        load_rules(p)
