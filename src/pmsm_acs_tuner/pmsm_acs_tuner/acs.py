"""Ant Colony System (Dorigo and Gambardella 1997) on the paper's planar digit graph, with
constraint handling and a local search of the colony's best tours (an archive of them, sampled
as in ACO for continuous domains, Socha and Dorigo 2008).

The graph (paper Fig. 12): ``L = G D`` lines of 10 digit nodes, ``D`` digits (default 5) for
each of the ``G`` gains (3 for Kp, Ki, Kd: 15 lines, 150 nodes). An ant leaves the origin and
picks one node (a digit ``j`` in 0..9) on each line in turn; its path decodes to the gains

    K_g = scale_g sum_{i=0}^{D-1} d_{g,i} 10^(point_g - 1 - i)

so ``point_g = 1`` is the paper's "one digit before the decimal point" (``d.dddd``, 0 to
9.9999) and ``point_g = 0`` gives ``0.ddddd``, ``point_g = 2`` ``dd.ddd``, ``point_g = -2``
``0.00ddddd``. The digits of one gain read as an integer ``n_g`` in ``0 .. 10^D - 1`` (its
*steps*: ``K_g = n_g`` times the gain's resolution).

Pheromone ``tau[i, j]`` lives on the nodes, heuristic ``eta[i, j]`` likewise. On line ``i`` a
graph ant draws ``q ~ U(0, 1)`` and chooses, with the pseudo-random proportional rule,

    j = argmax_j tau[i, j] eta[i, j]^beta                      if q <= q0   (exploitation)
    P(j) = tau[i, j] eta[i, j]^beta / sum_l tau[i, l] eta[i, l]^beta   otherwise (exploration)

(ties of the argmax broken uniformly at random). Ants move in step, line by line; each node
an ant takes gets the local update

    tau[i, j] <- (1 - rho) tau[i, j] + rho tau0

Local search (``archive > 0``): the ``archive`` best distinct tours found so far are kept,
ranked (below); of the ``ants`` of an iteration, ``round(local ants)`` (at most ``ants - 1``:
one graph ant at least) are not built on the graph but sampled around archived tours: an
archive ant picks the tour of rank ``l`` (0 = best) with a probability proportional to

    w_l = exp(-l^2 / (2 (q k)^2))            (k: tours in the archive)

and draws each gain's steps from a normal law about that tour's,
``n_g ~ N(n_{l,g}, sigma_g)``, ``sigma_g = xi sum_e |n_{e,g} - n_{l,g}| / (k - 1)`` (the
archive's spread, at least half a step), rounded and clipped to the graph: every candidate is
still a path of the graph. The archive is ACO_R's pheromone; as it contracts around the best
basin the steps shrink to the last digit.

Once every ant has a path, the colony is evaluated at once (one batched call of the cost).
Constraints (``feasible_below``): a tour is *feasible* when its cost is below the threshold the
caller passes (the tuner's candidates that miss a constraint score at least ``cost.worst``,
raised by how far they miss it). Tours rank feasible first, the feasible ones by cost, the
others by their cost, that is by their violation; the best tour so far is the first in that
order. The pheromone follows the feasible tours only once there is one: the global update
deposits on the best tour so far (so on the best feasible one), and only feasible archived
tours are sampled around (the infeasible ones still set the spread until feasible ones replace
them). The global update

    tau[i, j] <- (1 - alpha) tau[i, j] + alpha / J_best

on the nodes of the best path. ``tau0 = 0`` means automatic: the first iteration runs on a
uniform pheromone (a uniform random sample of the graph) and then ``tau0 = 1 / (L J_1)`` with
``J_1`` the best cost of that sample (the analogue of ACS's ``1 / (n L_nn)``); when the first
feasible tour appears, the pheromone is set again to ``tau0 = 1 / (L J_f)`` with ``J_f`` its
cost, so that the deposit of a feasible tour is not millions of times the pheromone laid while
none was (which froze the colony on the first feasible tour it met). A feasible seed: tours
passed in ``initial`` (e.g. a design that meets the constraints) replace the first ants of
the first iteration; without one, the ranking by violation drives the first iterations
towards the constraints.

Restart on stagnation: after ``restart`` iterations without any improvement of the best tour,
the pheromone is set back to ``tau0 = 1 / (L J_best)``, the archive keeps its best tour only,
and the next iteration is again a uniform sample of the graph (the best tour is kept).

Heuristics: ``uniform`` (``eta = 1``) or ``best`` (``eta[i, j] = 1 / (1 + |j - b_i|)`` with
``b`` the best path so far, so that digits next to the best one are tried first; uniform until
a first path is known and in the iteration after a restart).

Budget: ``iterations`` at most, and with ``evaluations_per_gain > 0`` at most
``ceil(evaluations_per_gain G / ants)`` (the same budget per searched gain for any number of
gains). Everything random is drawn from ``numpy.random.default_rng(seed)`` in a fixed order, so
a run is deterministic for a seed. Early stop after ``patience`` iterations without a relative
improvement of ``tol`` (``patience = 0``: never). ``archive = 0``, ``restart = 0`` is the ACS
of the paper alone.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from pmsm_common.jit import njit

__all__ = ['HEURISTICS', 'AcsParams', 'AcsResult', 'Encoding', 'acs_minimize']

HEURISTICS = ('best', 'uniform')
NDIGITS = 10


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


@dataclass(frozen=True)
class Encoding:
    """How a path of digits decodes to gains.

    Attributes
    ----------
    points : tuple of int
        Digits before the decimal point, per gain (may be <= 0 or > digits).
    scales : tuple of float > 0
        Multiplier per gain [gain unit].
    digits : int >= 1
        Digits (graph lines) per gain.
    """

    points: tuple[int, ...] = (1, 1, 1)
    scales: tuple[float, ...] = (1.0, 1.0, 1.0)
    digits: int = 5

    def __post_init__(self) -> None:
        if not _is_int(self.digits) or not 1 <= self.digits <= 12:
            raise ValueError(f'encoding.digits must be an integer in 1..12, got {self.digits!r}')
        pts, scl = tuple(self.points), tuple(self.scales)
        if len(pts) == 0 or len(pts) != len(scl):
            raise ValueError('encoding.points and encoding.scales must have one entry per gain')
        for p in pts:
            if not _is_int(p) or not -12 <= p <= 12:
                raise ValueError(f'encoding.points must be integers in -12..12, got {p!r}')
        for s in scl:
            if not _is_num(s) or not math.isfinite(s) or s <= 0:
                raise ValueError(f'encoding.scales must be finite and > 0, got {s!r}')
        object.__setattr__(self, 'points', tuple(int(p) for p in pts))
        object.__setattr__(self, 'scales', tuple(float(s) for s in scl))

    @property
    def n_gains(self) -> int:
        return len(self.points)

    @property
    def n_lines(self) -> int:
        return self.n_gains * self.digits

    @property
    def weights(self) -> np.ndarray:
        """Place value of each line, shape (n_gains, digits) [gain unit]."""
        i = np.arange(self.digits)
        p = np.asarray(self.points)[:, None]
        return np.asarray(self.scales)[:, None] * 10.0 ** (p - 1 - i[None, :])

    @property
    def resolution(self) -> np.ndarray:
        """Smallest step of each gain (the last digit's value)."""
        return self.weights[:, -1].copy()

    @property
    def max_value(self) -> np.ndarray:
        """Largest value of each gain (all digits 9)."""
        return 9.0 * self.weights.sum(axis=1)

    def decode(self, paths) -> np.ndarray:
        """Gains of paths ``(B, n_lines)`` of digits -> ``(B, n_gains)``."""
        paths = np.asarray(paths)
        d = paths.reshape(paths.shape[0], self.n_gains, self.digits)
        return (d * self.weights[None]).sum(axis=2)

    def encode(self, values) -> np.ndarray:
        """Nearest paths ``(B, n_lines)`` for gains ``(B, n_gains)`` (clipped to the range)."""
        v = np.atleast_2d(np.asarray(values, dtype=float))
        w = self.weights
        steps = np.rint(np.clip(v / w[None, :, -1], 0.0, None))
        return self.paths(np.minimum(steps, 10 ** self.digits - 1).astype(np.int64))

    def steps(self, paths) -> np.ndarray:
        """Each gain's digits read as one integer, ``(B, n_lines)`` -> ``(B, n_gains)``: the
        gain in units of its resolution (``0 .. 10^digits - 1``)."""
        paths = np.asarray(paths, dtype=np.int64)
        d = paths.reshape(paths.shape[0], self.n_gains, self.digits)
        return d @ (10 ** np.arange(self.digits - 1, -1, -1, dtype=np.int64))

    def paths(self, steps) -> np.ndarray:
        """The paths of integer steps ``(B, n_gains)`` in ``0 .. 10^digits - 1``."""
        n = np.array(steps, dtype=np.int64, copy=True, ndmin=2)
        out = np.empty((n.shape[0], self.n_gains, self.digits), dtype=np.int64)
        for i in range(self.digits - 1, -1, -1):
            out[:, :, i] = n % 10
            n //= 10
        return out.reshape(out.shape[0], self.n_lines)


@dataclass(frozen=True)
class AcsParams:
    """Ant Colony System settings (see the module docstring for the equations).

    Attributes
    ----------
    ants : int >= 1
        Colony size (candidates evaluated per iteration): graph ants and archive ants.
    iterations : int >= 0
        Number of iterations (0: from ``evaluations_per_gain``, :meth:`for_gains`).
    q0 : float in [0, 1]
        Probability of exploitation.
    beta : float >= 0
        Weight of the heuristic.
    rho : float in [0, 1]
        Local evaporation.
    alpha : float in (0, 1]
        Global evaporation / deposit.
    tau0 : float >= 0
        Initial and local-update pheromone (0: automatic).
    heuristic : {'best', 'uniform'}
    patience : int >= 0
        Stop after this many iterations without improvement (0: never).
    tol : float >= 0
        Relative improvement that counts.
    seed : int >= 0
    archive : int >= 0
        Best distinct tours kept for the local search (0: none, every ant a graph ant).
    local : float in [0, 1]
        Fraction of the ants sampled around the archive (at most ``ants - 1``).
    q : float > 0
        Locality of the archive sampling: rank weights ``exp(-l^2 / (2 (q k)^2))``.
    xi : float > 0
        Width of the archive sampling (times the archive's mean distance).
    restart : int >= 0
        Restart after this many iterations without improvement (0: never).
    evaluations_per_gain : int >= 0
        With ``iterations`` 0: cost evaluations per searched gain, ``ceil(evaluations_per_gain
        G / ants)`` iterations for ``G`` gains (the same budget per gain for PID and FSTOPID).
    """

    ants: int = 20
    iterations: int = 0
    q0: float = 0.5
    beta: float = 2.0
    rho: float = 0.5
    alpha: float = 0.1
    tau0: float = 0.0
    heuristic: str = 'best'
    patience: int = 0
    tol: float = 1e-9
    seed: int = 0
    archive: int = 60
    local: float = 0.9
    q: float = 0.1
    xi: float = 0.7
    restart: int = 8
    evaluations_per_gain: int = 333

    def __post_init__(self) -> None:
        def bad(name, why):
            return ValueError(f'acs.{name} {why}, got {getattr(self, name)!r}')

        for name, lo, hi in (('ants', 1, 100000), ('iterations', 0, 1000000),
                             ('patience', 0, 1000000), ('seed', 0, 2**63 - 1),
                             ('archive', 0, 100000), ('restart', 0, 1000000),
                             ('evaluations_per_gain', 0, 10**9)):
            v = getattr(self, name)
            if not _is_int(v) or not lo <= v <= hi:
                raise bad(name, f'must be an integer in {lo}..{hi}')
        for name in ('q0', 'beta', 'rho', 'alpha', 'tau0', 'tol', 'local', 'q', 'xi'):
            v = getattr(self, name)
            if not _is_num(v) or not math.isfinite(v) or v < 0:
                raise bad(name, 'must be a finite number >= 0')
        for name in ('q0', 'rho', 'alpha', 'local'):
            if getattr(self, name) > 1:
                raise bad(name, 'must be <= 1')
        for name in ('alpha', 'q', 'xi'):
            if getattr(self, name) == 0:
                raise bad(name, 'must be > 0')
        if self.heuristic not in HEURISTICS:
            raise bad('heuristic', f'must be one of {HEURISTICS}')
        if self.iterations == 0 and self.evaluations_per_gain == 0:
            raise bad('iterations', 'must be >= 1 when acs.evaluations_per_gain is 0')

    def for_gains(self, n_gains: int) -> AcsParams:
        """These settings for a search over ``n_gains`` gains: ``iterations`` 0 replaced by
        ``ceil(evaluations_per_gain n_gains / ants)`` (at least 1)."""
        if self.iterations:
            return self
        n = max(1, math.ceil(self.evaluations_per_gain * int(n_gains) / self.ants))
        return replace(self, iterations=n)


@dataclass
class AcsResult:
    """Outcome of :func:`acs_minimize`.

    Attributes
    ----------
    x : ndarray (n_gains,)
        Best gains found.
    cost : float
        Their cost.
    path : ndarray (n_lines,) int
        Their digit path.
    evaluations : int
        Cost evaluations made.
    iterations : int
        Iterations run.
    stopped_early : bool
        True when ``patience`` ended the run (or ``should_stop`` did).
    history : list of dict
        Per iteration: iteration, best_cost, iteration_best, iteration_median, evaluations,
        seconds, feasible (the best tour so far is), restarts (so far).
    tau : ndarray (n_lines, 10)
        Final pheromone.
    seconds : float
    feasible : bool
        The best tour is feasible (its cost below ``feasible_below``).
    restarts : int
        Restarts on stagnation.
    """

    x: np.ndarray
    cost: float
    path: np.ndarray
    evaluations: int
    iterations: int
    stopped_early: bool
    history: list[dict] = field(default_factory=list)
    tau: np.ndarray | None = None
    seconds: float = 0.0
    feasible: bool = True
    restarts: int = 0


@njit
def _construct(tau, weight, rand, q0, rho, tau0, paths):
    """Build every ant's path line by line, in place on ``tau`` and ``paths`` (M, L)."""
    m = rand.shape[0]
    n_lines = tau.shape[0]
    nd = tau.shape[1]
    w = np.empty(nd)
    for i in range(n_lines):
        for a in range(m):
            total = 0.0
            wmax = -1.0
            for j in range(nd):
                w[j] = tau[i, j] * weight[i, j]
                total += w[j]
                if w[j] > wmax:
                    wmax = w[j]
            pick = nd - 1
            if rand[a, i, 0] <= q0:
                # Exploitation: the argmax, ties broken uniformly by the second draw.
                nt = 0
                for j in range(nd):
                    if w[j] >= wmax:
                        nt += 1
                which = int(rand[a, i, 1] * nt)
                if which >= nt:
                    which = nt - 1
                for j in range(nd):
                    if w[j] >= wmax:
                        if which == 0:
                            pick = j
                            break
                        which -= 1
            else:
                target = rand[a, i, 1] * total
                acc = 0.0
                for j in range(nd):
                    acc += w[j]
                    if target < acc:
                        pick = j
                        break
            paths[a, i] = pick
            tau[i, pick] = (1.0 - rho) * tau[i, pick] + rho * tau0


def _heuristic_weight(kind: str, best_path, n_lines: int, beta: float) -> np.ndarray:
    if kind == 'uniform' or best_path is None:
        return np.ones((n_lines, NDIGITS))
    j = np.arange(NDIGITS)[None, :]
    eta = 1.0 / (1.0 + np.abs(j - np.asarray(best_path)[:, None]))
    return eta ** beta


def _archive_weights(costs: np.ndarray, q: float, feasible_below: float) -> np.ndarray:
    """Probabilities ``(k,)`` of the archived tours (ranked, best first) as the centre of an
    archive ant: ``exp(-l^2 / (2 (q k)^2))`` by rank ``l``, zero for the infeasible ones once
    the archive holds a feasible one."""
    k = costs.size
    w = np.exp(-np.arange(k) ** 2 / (2.0 * (q * k) ** 2))
    feasible = costs < feasible_below
    if feasible.any():
        w = np.where(feasible, w, 0.0)
    return w / w.sum()


def _archive_ants(rng, steps: np.ndarray, costs: np.ndarray, n: int, params: AcsParams,
                  feasible_below: float, top: int) -> np.ndarray:
    """Steps ``(n, G)`` of ``n`` archive ants around the archive ``steps (k, G)`` ranked by
    ``costs (k,)`` (module docstring)."""
    k = costs.size
    centre = rng.choice(k, size=n, p=_archive_weights(costs, params.q, feasible_below))
    e = steps.astype(float)
    spread = np.abs(e[None, :, :] - e[centre][:, None, :]).sum(axis=1) / max(k - 1, 1)
    sigma = np.maximum(params.xi * spread, 0.5)
    x = e[centre] + sigma * rng.standard_normal((n, steps.shape[1]))
    return np.clip(np.rint(x), 0, top).astype(np.int64)


def _ranked_archive(steps: np.ndarray, costs: np.ndarray, size: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The ``size`` best distinct tours of ``steps (B, G)`` by ``costs (B,)``: feasible
    first (their costs are below every infeasible one's), then by cost (the violation)."""
    _, first = np.unique(steps, axis=0, return_index=True)
    order = first[np.argsort(costs[first], kind='stable')][:size]
    return steps[order], costs[order]


def acs_minimize(cost_fn: Callable[[np.ndarray], np.ndarray], encoding: Encoding,
                 params: AcsParams = AcsParams(),
                 progress: Callable[[dict], None] | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 feasible_below: float = math.inf, initial=None) -> AcsResult:
    """Minimize ``cost_fn`` over the digit graph of ``encoding`` with the Ant Colony System.

    Parameters
    ----------
    cost_fn : callable
        ``cost_fn(x)`` with ``x`` of shape ``(ants, n_gains)`` returns the costs ``(ants,)``
        (lower is better, finite, >= 0; use a large finite value for a failed candidate).
    encoding : Encoding
    params : AcsParams
    progress : callable, optional
        Called after each iteration with that iteration's history entry.
    should_stop : callable, optional
        Polled after each iteration; True ends the run (reported as stopped early).
    feasible_below : float, optional
        A tour is feasible when its cost is below this (default: every finite cost); the
        caller's infeasible tours must cost at least this, more the more they miss.
    initial : array_like (k, n_gains), optional
        Gains (e.g. a design that meets the constraints) that replace the first ``k`` ants
        of the first iteration (at most ``ants``).

    Returns
    -------
    AcsResult
    """
    t0 = time.perf_counter()
    params = params.for_gains(encoding.n_gains)
    rng = np.random.default_rng(params.seed)
    n_lines = encoding.n_lines
    top = 10 ** encoding.digits - 1
    m = params.ants
    n_local = min(m - 1, round(params.local * m)) if params.archive else 0
    seed_paths = None if initial is None else encoding.encode(initial)[:m]
    tau0 = float(params.tau0)
    auto_tau0 = tau0 == 0.0
    tau = np.full((n_lines, NDIGITS), 1.0 if auto_tau0 else tau0)
    rows = np.arange(n_lines)
    arch_steps = np.empty((0, encoding.n_gains), dtype=np.int64)
    arch_cost = np.empty(0)
    best_path = None
    best_cost = math.inf
    best_x = None
    history: list[dict] = []
    evaluations = 0
    since_improved = 0
    since_any = 0
    restarts = 0
    fresh = True       # this iteration is a uniform sample of the graph (first, after restart)
    stopped = False
    it = 0
    for it in range(1, params.iterations + 1):
        n_arch = n_local if (not fresh and arch_cost.size) else 0
        n_graph = m - n_arch
        rand = rng.random((n_graph, n_lines, 2))
        weight = _heuristic_weight(params.heuristic, None if fresh else best_path, n_lines,
                                   params.beta)
        # A fresh iteration on the automatic tau0 samples the graph uniformly.
        uniform = fresh and auto_tau0
        paths = np.empty((n_graph, n_lines), dtype=np.int64)
        _construct(tau, weight, rand, 0.0 if uniform else params.q0,
                   0.0 if uniform else params.rho, tau0, paths)
        if n_arch:
            local = _archive_ants(rng, arch_steps, arch_cost, n_arch, params, feasible_below,
                                  top)
            paths = np.concatenate([paths, encoding.paths(local)])
        if it == 1 and seed_paths is not None:
            paths[:seed_paths.shape[0]] = seed_paths
        x = encoding.decode(paths)
        c = np.asarray(cost_fn(x), dtype=float).reshape(-1)
        if c.shape != (m,):
            raise ValueError(f'cost_fn returned shape {c.shape}, expected ({m},)')
        c = np.where(np.isfinite(c), c, np.finfo(float).max)
        evaluations += m
        if params.archive:
            arch_steps, arch_cost = _ranked_archive(
                np.concatenate([arch_steps, encoding.steps(paths)]),
                np.concatenate([arch_cost, c]), params.archive)
        k = int(np.argmin(c))
        was_feasible = best_cost < feasible_below
        improved = c[k] < best_cost - params.tol * abs(best_cost) if math.isfinite(
            best_cost) else True
        if c[k] < best_cost:
            best_cost = float(c[k])
            best_path = paths[k].copy()
            best_x = x[k].copy()
            since_any = 0
        else:
            since_any += 1
        since_improved = 0 if improved else since_improved + 1
        feasible = best_cost < feasible_below
        if auto_tau0 and (it == 1 or (feasible and not was_feasible)):
            # tau0 from the first sample's best, again from the first feasible tour's cost
            tau0 = 1.0 / (n_lines * max(best_cost, 1e-300))
            tau[:] = tau0
        fresh = False
        if params.restart and since_any >= params.restart:
            if auto_tau0:
                tau0 = 1.0 / (n_lines * max(best_cost, 1e-300))
            tau[:] = tau0
            arch_steps, arch_cost = arch_steps[:1], arch_cost[:1]
            since_any = 0
            restarts += 1
            fresh = True
        deposit = 1.0 / max(best_cost, 1e-300)
        tau[rows, best_path] = (1.0 - params.alpha) * tau[rows, best_path] + (
            params.alpha * deposit)
        entry = {'iteration': it, 'best_cost': best_cost, 'iteration_best': float(c[k]),
                 'iteration_median': float(np.median(c)), 'evaluations': evaluations,
                 'seconds': time.perf_counter() - t0, 'feasible': feasible,
                 'restarts': restarts}
        history.append(entry)
        if progress is not None:
            progress(entry)
        if params.patience and since_improved >= params.patience:
            stopped = True
            break
        if should_stop is not None and should_stop():
            stopped = True
            break
    return AcsResult(x=best_x, cost=best_cost, path=best_path, evaluations=evaluations,
                     iterations=it, stopped_early=stopped, history=history, tau=tau,
                     seconds=time.perf_counter() - t0, feasible=best_cost < feasible_below,
                     restarts=restarts)
