"""The graph's parameter YAML for the node declares exactly the node's parameters."""

from pathlib import Path

import pytest
import yaml

CONFIG = Path(__file__).resolve().parents[3] / 'src/pmsm_bringup/config/identification.yaml'


def test_yaml_matches_declared_parameters():
    pytest.importorskip('rclpy')
    from pmsm_identification.identification_node import PARAMS

    doc = yaml.safe_load(CONFIG.read_text())
    params = doc['/**/identification']['ros__parameters']
    assert set(params) == set(PARAMS)
    for k, v in params.items():
        default = PARAMS[k][0]
        if isinstance(default, float):
            assert v == pytest.approx(default), k
        else:
            assert v == default, k
