"""ACS on synthetic costs: known optimum, determinism, encoding, validation."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_acs_tuner.acs import AcsParams, Encoding, acs_minimize


def test_encoding_paper_setting_and_round_trip():
    enc = Encoding(points=(1, 1, 1), scales=(1.0, 1.0, 1.0))
    assert enc.n_lines == 15
    np.testing.assert_allclose(enc.max_value, [9.9999] * 3)
    path = np.array([[1, 2, 3, 4, 5, 0, 0, 0, 0, 1, 9, 9, 9, 9, 9]])
    np.testing.assert_allclose(enc.decode(path), [[1.2345, 0.0001, 9.9999]])
    np.testing.assert_array_equal(enc.encode(enc.decode(path)), path)
    # The paper's own gains are out of reach of d.dddd:
    assert np.all(enc.decode(enc.encode([[60.0, 20.0, 3.0]])) <= 9.9999)


def test_encoding_points_and_scales():
    enc = Encoding(points=(0, 2, -2), scales=(1.0, 1.0, 2.0))
    np.testing.assert_allclose(enc.resolution, [1e-5, 1e-3, 2e-7])
    np.testing.assert_allclose(enc.max_value, [0.99999, 99.999, 2 * 0.0099999])
    with pytest.raises(ValueError):
        Encoding(points=(1, 1), scales=(1.0,))
    with pytest.raises(ValueError):
        Encoding(scales=(1.0, 0.0, 1.0))


def _bowl(opt):
    opt = np.asarray(opt)

    def f(x):
        return np.sum(((x - opt) / (1 + np.abs(opt))) ** 2, axis=1) + 0.01

    return f


def test_finds_the_exact_optimum_of_a_digit_cost():
    enc = Encoding(points=(1, 1, 1), scales=(1.0, 1.0, 1.0))
    opt = np.array([[3.1416, 0.5772, 7.0711]])
    target = enc.encode(opt)[0]

    def f(x):
        return np.abs(enc.encode(x) - target).sum(axis=1).astype(float)

    # Exploitation-heavy settings suit a separable cost.
    r = acs_minimize(f, enc, AcsParams(ants=20, iterations=100, q0=0.9, rho=0.1, beta=1.0,
                                       heuristic='uniform', seed=3))
    np.testing.assert_allclose(r.x, opt[0], atol=1e-12)
    assert r.cost == 0.0
    assert r.evaluations == 20 * r.iterations


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_gets_close_to_the_optimum_of_a_smooth_bowl(seed):
    enc = Encoding(points=(1, 1, 1), scales=(1.0, 1.0, 1.0))
    opt = [3.1416, 0.5772, 7.0711]
    r = acs_minimize(_bowl(opt), enc, AcsParams(ants=20, iterations=300, seed=seed))
    assert r.cost < 0.0105   # optimum 0.01
    np.testing.assert_allclose(r.x, opt, rtol=0.05)


def test_better_than_random_search_at_equal_evaluations():
    enc = Encoding(points=(1, 1, 1), scales=(1.0, 1.0, 1.0))
    f = _bowl([3.1416, 0.5772, 7.0711])
    r = acs_minimize(f, enc, AcsParams(ants=20, iterations=50, seed=0))
    rng = np.random.default_rng(0)
    rand = f(enc.decode(rng.integers(0, 10, size=(1000, 15)))).min()
    assert r.cost < rand


def test_deterministic_for_a_seed():
    enc = Encoding()
    f = _bowl([1.0, 2.0, 3.0])
    a = acs_minimize(f, enc, AcsParams(ants=10, iterations=20, seed=7))
    b = acs_minimize(f, enc, AcsParams(ants=10, iterations=20, seed=7))
    c = acs_minimize(f, enc, AcsParams(ants=10, iterations=20, seed=8))
    np.testing.assert_array_equal(a.path, b.path)
    assert [h['best_cost'] for h in a.history] == [h['best_cost'] for h in b.history]
    np.testing.assert_array_equal(a.tau, b.tau)
    assert not np.array_equal(a.tau, c.tau)


def test_history_is_monotone_and_early_stop():
    f = _bowl([1.0, 2.0, 3.0])
    r = acs_minimize(f, Encoding(), AcsParams(ants=10, iterations=500, patience=5, seed=1))
    best = [h['best_cost'] for h in r.history]
    assert all(b1 <= b0 for b0, b1 in zip(best, best[1:], strict=False))
    assert r.stopped_early and r.iterations < 500


def test_should_stop_and_progress_callbacks():
    seen = []
    r = acs_minimize(_bowl([1.0, 1.0, 1.0]), Encoding(), AcsParams(ants=5, iterations=50),
                     progress=seen.append, should_stop=lambda: len(seen) >= 3)
    assert r.iterations == 3 and len(seen) == 3 and r.stopped_early


def test_uniform_heuristic_and_fixed_tau0_run():
    r = acs_minimize(_bowl([1.0, 2.0, 3.0]), Encoding(),
                     AcsParams(ants=10, iterations=30, heuristic='uniform', tau0=0.5))
    assert np.isfinite(r.cost)


def test_non_finite_costs_are_worst_not_best():
    def f(x):
        c = np.sum(x, axis=1)
        c[0] = np.nan
        return c

    r = acs_minimize(f, Encoding(), AcsParams(ants=5, iterations=3))
    assert np.isfinite(r.cost)


@pytest.mark.parametrize('kw', [{'ants': 0}, {'iterations': 0}, {'q0': 1.5}, {'rho': -0.1},
                                {'alpha': 0.0}, {'heuristic': 'greedy'}, {'ants': 2.5},
                                {'beta': float('inf')}, {'seed': -1}])
def test_nonsense_parameters_refused(kw):
    with pytest.raises(ValueError, match='acs'):
        AcsParams(**kw)
