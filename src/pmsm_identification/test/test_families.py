"""The registry of identification model families: every structure name, default and label
comes from it, so a family registered there reaches the fit, the node's parameter and the CLI
without edits elsewhere."""

from __future__ import annotations

import numpy as np
import pytest
from pmsm_identification.families import FAMILIES, Family

from pmsm_identification import families, nls, synthetic


def test_every_family_parses_to_its_shape_and_the_defaults_are_the_fits_defaults():
    for name, fam in FAMILIES.items():
        st = nls.parse_structure(name)
        assert (st.n_poles, st.n_zeros, st.delay) == (fam.n_poles, fam.n_zeros, 0)
        assert st.name == name
        assert nls.parse_structure(f'{name}d1.5').delay == 1.5
    assert nls.DEFAULT_STRUCTURES == families.DEFAULT == ('p1', 'p2', 'p2z1', 'p3')
    assert all(FAMILIES[n].default for n in families.DEFAULT)


def test_an_unregistered_family_is_refused_naming_the_known_ones():
    with pytest.raises(ValueError, match='unknown model family .p3z2. .one of p1, p2, p2z1'):
        nls.parse_structure('p3z2d1')
    with pytest.raises(ValueError, match='unknown model structure'):
        nls.parse_structure('q2')
    with pytest.raises(ValueError, match='its name must be'):
        Family('p2', 2, 1, 'misnamed')


def test_describe_names_poles_zeros_and_delay():
    assert families.describe('p2z1d2.3') == 'p2z1: 2 poles, 1 zero, input delay 2.3 samples'
    assert families.describe('p1') == 'p1: 1 pole'
    assert families.describe('whatever') == 'whatever'


def test_a_registered_family_reaches_the_node_parameter_and_the_fit(monkeypatch):
    from pmsm_identification.identification_node import PARAMS

    check = PARAMS['structures'].validate
    with pytest.raises(Exception, match='unknown model family'):
        check(['p3z2'])
    monkeypatch.setitem(FAMILIES, 'p3z2', Family('p3z2', 3, 2, 'a test family'))
    assert check(['p2', 'p3z2d1']) == ['p2', 'p3z2d1']
    # and the fit takes it: a p2 drive seen through a p3z2 shape fits as well as p2 does
    num, den = synthetic.table1_tf()
    ts = 1e-3
    u = np.repeat(np.random.default_rng(0).choice([-1.0, 1.0], 200), 10)
    y = nls.simulate_tf(num, den, ts, u)
    fit = nls.fit_structure('p3z2', u, y, ts)
    assert fit.structure.name == 'p3z2' and fit.fit_percent > 99.0
