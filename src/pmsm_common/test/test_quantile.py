from __future__ import annotations

import numpy as np
import pytest
from pmsm_common.quantile import percentiles


def test_percentiles_are_numpys_linear_percentiles():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 10, 999, 1000, 4097):
        x = rng.exponential(300.0, n)
        np.testing.assert_allclose(percentiles(x, (0.0, 50.0, 99.0, 100.0)),
                                   np.percentile(x, [0.0, 50.0, 99.0, 100.0]),
                                   rtol=1e-12, atol=1e-9)
    assert percentiles(np.array([7, 3], dtype=np.int64), (50.0,)) == [5.0]


def test_percentiles_of_nothing_is_an_error():
    with pytest.raises(ValueError, match='empty'):
        percentiles(np.array([]), (50.0,))
