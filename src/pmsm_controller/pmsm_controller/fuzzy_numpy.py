"""The fuzzy self-tuner of :mod:`pmsm_controller.fuzzy` in plain vectorized numpy.

Same inference and the same exact centroid (breakpoints at corners, clip points, edge-edge and
edge-level intersections; exact integrals of the linear pieces), vectorized over the batch
with a fixed breakpoint set per output. It is the baseline the numba kernels are measured
against, and a second implementation the tests compare them with.
"""

from __future__ import annotations

import numpy as np

__all__ = ['tri_numpy', 'clip_levels_numpy', 'centroid_numpy', 'fuzzy_multipliers_numpy']


def tri_numpy(x: np.ndarray, mf: np.ndarray) -> np.ndarray:
    """Memberships ``(..., N)`` of ``x`` (...) in the triangles ``mf`` (N, 3)."""
    x = np.asarray(x)[..., None]
    a, b, c = mf[:, 0], mf[:, 1], mf[:, 2]
    up = (x - a) / np.where(b > a, b - a, 1.0)
    dn = (c - x) / np.where(c > b, c - b, 1.0)
    out = np.where((x > a) & (x < b), up, 0.0)
    out = np.where((x > b) & (x < c), dn, out)
    return np.where(x == b, 1.0, out)


def clip_levels_numpy(en: np.ndarray, den: np.ndarray, tables) -> np.ndarray:
    """Clip levels ``(B, 3, 7)`` (Mamdani min for AND, max over rules per output set)."""
    me = tri_numpy(en, tables.in_mf[0])
    md = tri_numpy(den, tables.in_mf[1])
    w = np.minimum(me[:, :, None], md[:, None, :]).reshape(en.shape[0], -1)
    no, ns = tables.out_mf.shape[0], tables.out_mf.shape[1]
    h = np.zeros((en.shape[0], no, ns))
    flat = tables.rules.reshape(no, -1)
    for o in range(no):
        for L in range(ns):
            sel = flat[o] == L
            if sel.any():
                h[:, o, L] = w[:, sel].max(axis=1)
    return h


def _edges(mf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b, c = mf[:, 0], mf[:, 1], mf[:, 2]
    s, t = [], []
    for k in range(mf.shape[0]):
        if b[k] > a[k]:
            s.append(1.0 / (b[k] - a[k]))
            t.append(-a[k] / (b[k] - a[k]))
        if c[k] > b[k]:
            s.append(-1.0 / (c[k] - b[k]))
            t.append(c[k] / (c[k] - b[k]))
    return np.array(s), np.array(t)


def centroid_numpy(mf: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Exact centroids ``(B,)`` of ``max_L min(h[:, L], tri_L)`` over the sets' hull."""
    lo, hi = mf[0, 0], mf[-1, 2]
    s, t = _edges(mf)
    i, j = np.triu_indices(s.size, 1)
    ds = s[i] - s[j]
    keep = ds != 0
    xee = (t[j][keep] - t[i][keep]) / ds[keep]
    static = np.concatenate(([lo, hi], mf.ravel(), xee))
    static = static[(static >= lo) & (static <= hi)]
    a, b, c = mf[:, 0], mf[:, 1], mf[:, 2]
    xr = a + h * (b - a)
    xf = c - h * (c - b)
    xel = (h[:, None, :] - t[None, :, None]) / s[None, :, None]
    B = h.shape[0]
    X = np.concatenate((np.broadcast_to(static, (B, static.size)), xr, xf,
                        xel.reshape(B, -1)), axis=1)
    X = np.clip(X, lo, hi)
    X.sort(axis=1)
    mu = np.minimum(tri_numpy(X, mf), h[:, None, :]).max(axis=2)
    x0, x1, m0, m1 = X[:, :-1], X[:, 1:], mu[:, :-1], mu[:, 1:]
    w = x1 - x0
    area = (0.5 * w * (m0 + m1)).sum(axis=1)
    moment = (w * (x0 * (2.0 * m0 + m1) + x1 * (m0 + 2.0 * m1)) / 6.0).sum(axis=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(area > 0.0, moment / area, np.nan)


def fuzzy_multipliers_numpy(en, den, tables) -> np.ndarray:
    """Gain multipliers ``(B, 3)`` (kp1, ki1, kd1); 1 where no rule fires."""
    en = np.clip(np.atleast_1d(np.asarray(en, dtype=np.float64)), -1.0, 1.0)
    den = np.clip(np.broadcast_to(np.asarray(den, dtype=np.float64), en.shape), -1.0, 1.0)
    h = clip_levels_numpy(en, den, tables)
    out = np.empty((en.shape[0], h.shape[1]))
    for o in range(h.shape[1]):
        c = centroid_numpy(tables.out_mf[o], h[:, o, :])
        out[:, o] = np.where(np.isnan(c), 1.0, c)
    return out
