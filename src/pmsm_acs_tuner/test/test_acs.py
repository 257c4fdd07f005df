"""ACS on synthetic costs: known optimum, constraints (feasibility first, feasible-only
reinforcement, seed), restart, budget, determinism, encoding, validation."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_acs_tuner.acs import (
    AcsParams,
    Encoding,
    _archive_weights,
    _ranked_archive,
    acs_minimize,
)

WORST = 1.0e6      # what an infeasible candidate costs at least (the tuner's cost.worst)


def test_encoding_paper_setting_and_round_trip():
    enc = Encoding(points=(1, 1, 1), scales=(1.0, 1.0, 1.0))
    assert enc.n_lines == 15
    np.testing.assert_allclose(enc.max_value, [9.9999] * 3)
    path = np.array([[1, 2, 3, 4, 5, 0, 0, 0, 0, 1, 9, 9, 9, 9, 9]])
    np.testing.assert_allclose(enc.decode(path), [[1.2345, 0.0001, 9.9999]])
    np.testing.assert_array_equal(enc.encode(enc.decode(path)), path)
    np.testing.assert_array_equal(enc.steps(path), [[12345, 1, 99999]])
    np.testing.assert_array_equal(enc.paths(enc.steps(path)), path)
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

    # The graph ants alone (no archive, no restart), exploitation-heavy: suits a cost that
    # is separable by digits (the archive's steps in gain values do not: not a smooth cost).
    r = acs_minimize(f, enc, AcsParams(ants=20, iterations=100, q0=0.9, rho=0.1, beta=1.0,
                                       heuristic='uniform', seed=3, archive=0, restart=0))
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


@pytest.mark.parametrize('kw', [{'ants': 0}, {'iterations': 0, 'evaluations_per_gain': 0},
                                {'iterations': -1}, {'q0': 1.5}, {'rho': -0.1},
                                {'alpha': 0.0}, {'heuristic': 'greedy'}, {'ants': 2.5},
                                {'beta': float('inf')}, {'seed': -1}, {'archive': -1},
                                {'local': 1.5}, {'q': 0.0}, {'xi': float('nan')},
                                {'restart': 2.5}, {'evaluations_per_gain': -3}])
def test_nonsense_parameters_refused(kw):
    with pytest.raises(ValueError, match='acs'):
        AcsParams(**kw)


# -- constraints ------------------------------------------------------------------------------

def _constrained(limit: float):
    """Minimize (x0 - 6)^2 + (x1 - 6)^2 subject to x0 + x1 <= limit on Encoding((1, 1)): the
    unconstrained optimum is infeasible, the constrained one is (limit / 2, limit / 2). An
    infeasible candidate costs WORST (1 + violation), as the tuner scores a missed margin."""
    calls = []

    def f(x):
        viol = np.maximum(0.0, x[:, 0] + x[:, 1] - limit)
        c = np.where(viol > 0, WORST * (1.0 + viol), ((x - 6.0) ** 2).sum(axis=1))
        calls.append((x.copy(), c.copy()))
        return c

    return f, calls


ENC2 = Encoding(points=(1, 1), scales=(1.0, 1.0))


def test_archive_ranks_feasible_first_then_by_violation():
    steps = np.array([[1, 0], [2, 0], [3, 0], [4, 0], [2, 0], [5, 0]])
    costs = np.array([WORST * 1.5, 7.0, WORST * 1.1, 3.0, 7.0, WORST])
    s, c = _ranked_archive(steps, costs, 10)
    # feasible by cost, then the infeasible by violation; the duplicate tour counted once
    np.testing.assert_array_equal(s[:, 0], [4, 2, 5, 3, 1])
    np.testing.assert_array_equal(c, [3.0, 7.0, WORST, WORST * 1.1, WORST * 1.5])
    s, c = _ranked_archive(steps, costs, 2)
    np.testing.assert_array_equal(s[:, 0], [4, 2])


def test_best_is_the_best_feasible_tour_evaluated_and_ahead_of_every_infeasible_one():
    f, calls = _constrained(6.0)
    seen = []
    r = acs_minimize(f, ENC2, AcsParams(ants=10, iterations=30, seed=2),
                     progress=seen.append, feasible_below=WORST)
    x = np.concatenate([a for a, _ in calls])
    c = np.concatenate([b for _, b in calls])
    assert r.feasible and r.cost < WORST and r.cost == c.min()
    assert x[:, 0][np.argmin(c)] + x[:, 1][np.argmin(c)] <= 6.0
    # within 1 % of the constrained optimum (3, 3), cost 18, on the constraint
    assert r.cost < 18.18 and r.x.sum() > 5.95
    # once a feasible tour was evaluated, the best so far is feasible, at every iteration
    n = 10
    for h in seen:
        so_far = c[:h['iteration'] * n]
        assert h['feasible'] == bool((so_far < WORST).any())
        assert h['best_cost'] == so_far.min()


def test_without_a_feasible_tour_the_least_violation_leads():
    f, calls = _constrained(-1.0)            # nothing is feasible
    r = acs_minimize(f, ENC2, AcsParams(ants=10, iterations=15, seed=0), feasible_below=WORST)
    assert not r.feasible and r.cost >= WORST
    c = np.concatenate([b for _, b in calls])
    assert r.cost == c.min()
    # the violation is driven down: the search ends near x = 0, the least violating corner
    assert r.x.sum() < 0.5


def test_archive_samples_around_feasible_tours_only_once_there_is_one():
    costs = np.array([1.0, 2.0, WORST, WORST * 1.2, WORST * 2.0])
    w = _archive_weights(costs, 0.5, WORST)
    assert w[2:].sum() == 0.0 and w[0] > w[1] > 0.0 and w.sum() == pytest.approx(1.0)
    # with no feasible tour: by rank, the least violation first
    w = _archive_weights(costs[2:], 0.5, WORST)
    assert np.all(w > 0) and w[0] > w[1] > w[2]
    # without a threshold every tour is feasible: the weights are the rank weights
    np.testing.assert_allclose(_archive_weights(costs, 0.5, np.inf), _ranks(5, 0.5))


def _ranks(k, q):
    w = np.exp(-np.arange(k) ** 2 / (2.0 * (q * k) ** 2))
    return w / w.sum()


def test_the_first_feasible_tour_resets_the_pheromone_scale():
    # Graph ants only. Before the first feasible tour tau0 = 1 / (L J_1) with J_1 ~ 1e6; the
    # deposit of a feasible tour (1 / J, J ~ 10) would then be ~1e6 times the pheromone
    # laid so far and freeze the colony on it. The reset keeps the ratio at the scale of L.
    f, calls = _constrained(2.0)
    r = acs_minimize(f, ENC2, AcsParams(ants=10, iterations=40, archive=0, restart=0,
                                        seed=1), feasible_below=WORST)
    first = next(i for i, (_, c) in enumerate(calls) if (c < WORST).any())
    assert first > 0 and r.feasible       # the first sample had no feasible tour
    assert r.tau.max() / r.tau.min() < 1e3
    # the colony kept exploring after it: many distinct tours in its last iterations
    late = np.concatenate([x for x, _ in calls[-10:]])
    assert np.unique(late, axis=0).shape[0] > 20


def test_a_feasible_seed_is_evaluated_first():
    f, calls = _constrained(0.2)
    seed = np.array([[0.05, 0.05]])
    r = acs_minimize(f, ENC2, AcsParams(ants=5, iterations=3, seed=0), feasible_below=WORST,
                     initial=seed)
    np.testing.assert_allclose(calls[0][0][0], seed[0])
    assert r.feasible and r.history[0]['feasible'] and r.cost <= calls[0][1][0]


# -- restart, budget, determinism -------------------------------------------------------------

def test_restart_after_stagnation():
    enc = Encoding()
    r = acs_minimize(lambda x: np.ones(x.shape[0]), enc,
                     AcsParams(ants=6, iterations=17, restart=4, seed=0))
    # no improvement after the first iteration: a restart every 4 iterations without one
    assert r.restarts == 4
    assert [h['restarts'] for h in r.history][3:10] == [0, 1, 1, 1, 1, 2, 2]
    r = acs_minimize(lambda x: np.ones(x.shape[0]), enc,
                     AcsParams(ants=6, iterations=5, restart=4, seed=0))
    # the restart at the last iteration set the pheromone back to tau0 = 1 / (L J_best):
    # off the best path it is exactly tau0
    off = np.ones_like(r.tau, dtype=bool)
    off[np.arange(enc.n_lines), r.path] = False
    assert r.restarts == 1
    np.testing.assert_array_equal(r.tau[off], 1.0 / enc.n_lines)


def test_restart_keeps_the_best_tour():
    f = _bowl([1.0, 2.0, 3.0])
    r = acs_minimize(f, Encoding(), AcsParams(ants=10, iterations=60, restart=2, seed=4))
    best = [h['best_cost'] for h in r.history]
    assert r.restarts > 0
    assert all(b1 <= b0 for b0, b1 in zip(best, best[1:], strict=False))
    assert r.cost == best[-1] == f(r.x[None, :])[0]


def test_budget_per_searched_gain():
    p = AcsParams()
    assert p.iterations == 0
    assert p.for_gains(3).iterations == 50          # 1000 evaluations for Kp, Ki, Kd
    assert p.for_gains(8).iterations == 134         # 2680 for the eight FSTOPID gains
    assert AcsParams(iterations=7).for_gains(8).iterations == 7
    r = acs_minimize(_bowl([1.0]), Encoding(points=(1,), scales=(1.0,)),
                     AcsParams(ants=10, evaluations_per_gain=35))
    assert r.iterations == 4 and r.evaluations == 40


@pytest.mark.parametrize('kw', [{}, {'archive': 0, 'restart': 0}, {'restart': 2}])
def test_deterministic_per_seed_with_constraints(kw):
    def run(seed):
        f, calls = _constrained(5.0)
        r = acs_minimize(f, ENC2, AcsParams(ants=8, iterations=25, seed=seed, **kw),
                         feasible_below=WORST, initial=[[1.0, 1.0]])
        return r, np.concatenate([x for x, _ in calls])

    a, xa = run(5)
    b, xb = run(5)
    c, xc = run(6)
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.tau, b.tau)
    def timeless(r):
        return [{k: v for k, v in h.items() if k != 'seconds'} for h in r.history]

    assert timeless(a) == timeless(b)
    assert a.restarts == b.restarts
    assert not np.array_equal(xa, xc)
