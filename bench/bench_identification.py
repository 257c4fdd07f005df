"""Identification figures: all four structures fitted on 8,000 samples, against a naive
baseline (least_squares on raw coefficients, each evaluation simulated by scipy.signal.lsim).

Data: an 8 s chirp (eq. 1, 0.2..60 Hz, 2.5 +- 2 V) at 1 kHz on the Table 1 plant, 12-bit
DAC/ADC quantization and 10 mV (speed-volt) noise, as in the acceptance test.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.optimize
import scipy.signal

from pmsm_identification import excitation, nls, synthetic

TS = 1e-3
STRUCTS = ('p1', 'p2', 'p2z1', 'p3')


def _data():
    num, den = synthetic.table1_tf()
    u = excitation.chirp(excitation.ChirpSpec(duration=8.0), TS)
    y = synthetic.measure(num, den, u, TS, noise_v=0.01, rng=np.random.default_rng(1))
    return u, y


def _best_of(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def _lsim_fit(u, y, st, x0_num, x0_den, max_nfev=300):
    """Naive output-error fit: raw coefficients, lsim (ZOH) per evaluation, 'trf'."""
    t = np.arange(u.size) * TS
    nn = st.n_zeros + 1
    u0 = u[0]

    def resid(p):
        num, den = p[:nn], np.concatenate([[1.0], p[nn:]])
        try:
            _, yy, _ = scipy.signal.lsim((num, den), u - u0, t, interp=False)
        except (ValueError, np.linalg.LinAlgError):
            return np.full_like(y, 1e6)
        r = yy + num[-1] / den[-1] * u0 - y
        return r if np.all(np.isfinite(r)) else np.full_like(y, 1e6)

    x0 = np.concatenate([x0_num, x0_den[1:]])
    res = scipy.optimize.least_squares(resid, x0, method='trf', max_nfev=max_nfev)
    return res


def run() -> dict:
    u, y = _data()
    t_fast, models = _best_of(lambda: nls.fit_all(u, y, TS, STRUCTS), 3)
    p2 = next(m for m in models if m.name == 'p2')
    k = p2.num[0] / (10 * math.pi)
    b, c = p2.den[1], p2.den[2]
    # baseline: same starting model for each structure (the ARX start of nls), lsim per eval
    starts = []
    for s in STRUCTS:
        st = nls.parse_structure(s)
        th, tau = nls._starts(st, u, y, TS, [])[0]
        n0, d0 = nls._tf_from_theta(th, st, tau, TS)
        starts.append((st, n0[-(st.n_zeros + 1):], d0))

    def baseline():
        return [_lsim_fit(u, y, st, n0, d0) for st, n0, d0 in starts]

    t_base, base = _best_of(baseline, 1)
    nfev_base = sum(r.nfev for r in base)
    base_p2 = base[1].x
    # one simulation of 8,000 samples each way
    num, den = p2.num, p2.den
    t_sim, _ = _best_of(lambda: [nls.simulate_tf(num, den, TS, u) for _ in range(100)], 3)
    tt = np.arange(u.size) * TS
    t_lsim, _ = _best_of(lambda: [scipy.signal.lsim((num, den), u, tt, interp=False)
                                  for _ in range(10)], 3)
    return {
        'identify_s_8k_all_structures': {
            'value': t_fast, 'unit': 's',
            'note': 'nls.fit_all p1,p2,p2z1,p3 on 8000 samples (ZOH+lfilter, log-pole '
                    'parameters, LM), median of 3; goal <= 2 s'},
        'identify_s_8k_baseline_lsim': {
            'value': t_base, 'unit': 's',
            'note': f'naive: raw coefficients, least_squares trf, scipy.signal.lsim per '
                    f'evaluation, same starts, max_nfev 300 each ({nfev_base} evals)'},
        'identify_speedup_vs_lsim': {
            'value': t_base / t_fast, 'unit': 'x', 'note': 'baseline / fit_all'},
        'identify_p2_k_rel_err_pct': {
            'value': 100 * abs(k / 2.144e4 - 1), 'unit': '%',
            'note': 'Table 1 k recovered from noisy 12-bit chirp data (acceptance <= 0.5)'},
        'identify_p2_b_rel_err_pct': {
            'value': 100 * abs(b / 92.0 - 1), 'unit': '%', 'note': 'Table 1 b, same data'},
        'identify_p2_c_rel_err_pct': {
            'value': 100 * abs(c / 2.2044e4 - 1), 'unit': '%', 'note': 'Table 1 c, same data'},
        'identify_baseline_p2_b_rel_err_pct': {
            'value': 100 * abs(base_p2[1] / 92.0 - 1), 'unit': '%',
            'note': 'b from the naive lsim baseline after its budget'},
        'identify_sim_us_8k_lfilter': {
            'value': 1e6 * t_sim / 100, 'unit': 'us',
            'note': 'one 8000-sample model response: zoh_tf + lfilter'},
        'identify_sim_us_8k_lsim': {
            'value': 1e6 * t_lsim / 10, 'unit': 'us',
            'note': 'the same response with scipy.signal.lsim (baseline)'},
    }
