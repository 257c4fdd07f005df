"""config/foxglove_layout.json: a Foxglove layout whose every plotted path exists on a channel
the view serves (the topic's message fields, or the JSON schema of a channel of the view's
own), and which holds the plots the live view is for."""

from __future__ import annotations

import importlib
import json
import re
from pathlib import Path

import pytest

LAYOUT = Path(__file__).resolve().parents[1] / 'config' / 'foxglove_layout.json'


def _panels(tree) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    return _panels(tree['first']) + _panels(tree['second'])


def _channels() -> dict[str, object]:
    """Topic -> message class (ROS topics) or JSON schema (the view's own channels), as the
    graph's view (graph.view: node ``view`` under the namespace) serves them."""
    from pmsm_bags.view_node import GAINS_SCHEMA, PROGRESS_SCHEMA, VIEW_TYPES
    from pmsm_bringup.graph import load_graph_config

    cfg = load_graph_config()
    own = f'{cfg.namespace}/{cfg.view_name}'
    out: dict[str, object] = {f'{own}/gains': GAINS_SCHEMA,
                              f'{own}/acs_progress': PROGRESS_SCHEMA}
    for topic, type_name in VIEW_TYPES.items():
        pkg, _, cls = type_name.split('/')
        out[topic] = getattr(importlib.import_module(f'{pkg}.msg'), cls)
    return out


def _resolves(kind, fields: list[str]) -> bool:
    """``fields`` (``velocity[0]`` style parts) exist in a message class or a JSON schema."""
    if isinstance(kind, dict):
        return len(fields) == 1 and fields[0] in kind['properties']
    for i, part in enumerate(fields):
        name, index = re.fullmatch(r'(\w+)(\[\d+\])?', part).groups()
        types = kind.get_fields_and_field_types()
        if name not in types:
            return False
        t = types[name]
        if index and not t.startswith('sequence<') and '[' not in t:
            return False
        if i + 1 < len(fields):
            base = re.sub(r'^sequence<(.*)>$', r'\1', t).split('[')[0]
            if '/' not in base:
                return False
            pkg, cls = base.split('/')
            kind = getattr(importlib.import_module(f'{pkg}.msg'), cls)
    return True


def _paths(cfg: dict) -> list[str]:
    out = [p['value'] for p in cfg.get('paths', [])]
    if cfg.get('xAxisVal') == 'custom':
        out.append(cfg['xAxisPath']['value'])
    return out


def test_layout_panels_are_the_tree():
    doc = json.loads(LAYOUT.read_text())
    assert set(_panels(doc['layout'])) == set(doc['configById'])
    assert all(k.startswith('Plot!') for k in doc['configById'])


def test_every_plotted_path_exists_on_a_served_channel():
    doc = json.loads(LAYOUT.read_text())
    channels = _channels()
    for panel, cfg in doc['configById'].items():
        for path in _paths(cfg):
            topic = max((t for t in channels if path.startswith(t + '.')), key=len,
                        default=None)
            assert topic is not None, f'{panel}: {path}: no channel of the view'
            fields = path[len(topic) + 1:].split('.')
            assert _resolves(channels[topic], fields), f'{panel}: {path}: no such field'


@pytest.mark.parametrize('needed', [
    {'/pmsm/speed.velocity[0]', '/pmsm/speed_reference.data'},
    {'/pmsm/voltage_command.data', '/pmsm/sim_plant/applied_voltage.data'},
    {'/pmsm/view/gains.kp_eff'}, {'/pmsm/view/gains.ki_eff'}, {'/pmsm/view/gains.kd_eff'},
    {'/pmsm/view/acs_progress.best_cost'},
])
def test_the_live_view_plots_are_there(needed):
    doc = json.loads(LAYOUT.read_text())
    assert any(needed <= set(_paths(cfg)) for cfg in doc['configById'].values()), needed


def test_acs_cost_is_plotted_by_iteration():
    doc = json.loads(LAYOUT.read_text())
    acs = [c for c in doc['configById'].values()
           if any('acs_progress' in p for p in _paths(c))]
    assert acs and all(c['xAxisVal'] == 'custom'
                       and c['xAxisPath']['value'].endswith('acs_progress.iteration')
                       for c in acs)
