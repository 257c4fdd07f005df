"""Every ``config/<node>.yaml`` against the node's ``PARAMS`` (pmsm_common.params.ParamSet).

A node module (``*_node.py``, found through the console scripts of ``src/*/setup.py``: the
executable name is the node name and the config file's stem) declares its parameters once, in
a module-level ``PARAMS``. Its config file may only hold parameters of that set, each with the
default's ROS type and the default value, unless it is listed below as a deliberate override
with the reason; every parameter of the set is in the file unless listed as left out on
purpose. A node module without a module-level ``PARAMS`` is skipped (and picked up as soon as
it has one).
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / 'src'

# (node, parameter) -> why the config file sets another value than the node's default.
OVERRIDES: dict[tuple[str, str], str] = {
    ('sim_plant', 'commanders'): 'the graph names its commanders; a bare node checks none',
    ('daq_bridge', 'commanders'): 'the graph names its commanders; a bare node checks none',
    ('fstpid_controller', 'plants'): 'the graph names its plants; a bare node checks none',
}
# (node, parameter) -> why the config file leaves a parameter of the node out.
NOT_IN_FILE: dict[tuple[str, str], str] = {
    ('daq_bridge', 'fake.fail_after'): 'fault injection of the fake backend, for tests only',
    ('daq_bridge', 'fake.fail_for'): 'fault injection of the fake backend, for tests only',
    ('daq_bridge', 'fake.noise_std'): 'signal model of the fake backend, for tests only',
    ('daq_bridge', 'fake.ripple_amplitude'): 'signal model of the fake backend, for tests only',
    ('daq_bridge', 'fake.ripple_hz'): 'signal model of the fake backend, for tests only',
    ('daq_bridge', 'fake.read_delay'): 'a deliberately slow fake device, for tests only',
    ('daq_bridge', 'fake.seed'): 'noise seed of the fake backend, for tests only',
}
# Drive values: every node takes them from the drive profile (pmsm_common/profiles/*.yaml), so
# the loop rate, the model and the converter limits live in one file. A parameter file that
# set one would be a second place to change it: they are left out, and a file that sets one
# fails. Each maps to the profile's value the node must default to.
DRIVE_VALUES: dict[str, dict[str, object]] = {
    'sim_plant': {'rate_hz': lambda d: d.rate_hz, 'num': lambda d: list(d.model.num),
                  'den': lambda d: list(d.model.den),
                  'speed_per_volt': lambda d: d.speed_per_volt, 'u_min': lambda d: d.u_min,
                  'u_max': lambda d: d.u_max, 'max_speed': lambda d: d.max_speed,
                  'io_delay': lambda d: d.timing.io_delay_s,
                  'io_jitter': lambda d: d.timing.io_jitter_s},
    'drift_watch': {'rate_hz': lambda d: d.rate_hz,
                    'watch.sigma_min': lambda d: d.converters.ai_lsb * d.speed_per_volt
                    / 12.0 ** 0.5},
    'fstpid_controller': {'rate_hz': lambda d: d.rate_hz, 'u_min': lambda d: d.u_min,
                          'u_max': lambda d: d.u_max,
                          'i_min': lambda d: -(d.u_max - d.u_min),
                          'i_max': lambda d: d.u_max - d.u_min},
    'acs_tuner': {'loop.ts': lambda d: d.ts, 'loop.u_min': lambda d: d.u_min,
                  'loop.u_max': lambda d: d.u_max,
                  'loop.io_delay': lambda d: d.timing.io_delay_s},
    'identification': {'speed_per_volt': lambda d: d.speed_per_volt,
                       'rate_hz': lambda d: d.rate_hz,
                       # the chirp's end follows the rate: min(60 Hz, 0.25 rate_hz)
                       'chirp.f1': lambda d: min(60.0, 0.25 * d.rate_hz)},
    'daq_bridge': {'rate_hz': lambda d: d.rate_hz, 'u_min': lambda d: d.u_min,
                   'u_max': lambda d: d.u_max,
                   'speed_per_volt': lambda d: d.speed_per_volt,
                   'max_rate_hz': lambda d: d.timing.max_rate_hz,
                   'ai_max_rate_hz': lambda d: d.timing.ai_max_rate_hz},
}
# node -> why a node with PARAMS has no config file.
NO_CONFIG: dict[str, str] = {
    'replay': 'started per bag by `pmsm` and the tests, with the bag and rate given explicitly',
}

_ENTRY = re.compile(r"""['"]\s*(\w+)\s*=\s*([\w.]+):main\s*['"]""")


def _node_modules() -> dict[str, str]:
    """Executable (= node) name -> module of every ``*_node`` console script."""
    out = {}
    for setup in sorted(SRC.glob('*/setup.py')):
        for exe, module in _ENTRY.findall(setup.read_text()):
            if module.endswith('_node'):
                out[exe] = module
    return out


def _config_files() -> dict[str, Path]:
    """Node name -> its parameter file (``/**/<name>: ros__parameters:``) under src/*/config."""
    out = {}
    for path in sorted(SRC.glob('*/config/*.yaml')):
        doc = yaml.safe_load(path.read_text())
        if isinstance(doc, dict) and f'/**/{path.stem}' in doc:
            out[path.stem] = path
    return out


def _params(module: str):
    from pmsm_common.params import ParamSet

    pset = getattr(importlib.import_module(module), 'PARAMS', None)
    return pset if isinstance(pset, ParamSet) else None


def _flatten(tree: dict, prefix: str = '') -> dict:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


def _ros_type(v) -> str:
    """The ROS parameter type a YAML value is read as (no int-to-double conversion)."""
    if isinstance(v, (list, tuple)):
        return (_ros_type(v[0]) if v else '?') + '[]'
    return {bool: 'bool', int: 'integer', float: 'double', str: 'string'}.get(type(v), '?')


MODULES = _node_modules()
CONFIGS = _config_files()


def test_the_lists_are_not_stale():
    assert set(CONFIGS) <= set(MODULES), 'a config file without a node executable'
    for node, _ in {**OVERRIDES, **NOT_IN_FILE}:
        assert node in CONFIGS, f'{node}: listed, but it has no config file'
    for node in NO_CONFIG:
        assert node in MODULES and node not in CONFIGS, f'{node}: NO_CONFIG is stale'


@pytest.mark.parametrize('node', sorted(CONFIGS))
def test_config_file_holds_the_node_defaults(node):
    pset = _params(MODULES[node])
    if pset is None:
        pytest.skip(f'{MODULES[node]} has no module-level PARAMS yet')
    doc = yaml.safe_load(CONFIGS[node].read_text())[f'/**/{node}']['ros__parameters']
    values = _flatten(doc)
    defaults = pset.defaults()
    unknown = sorted(set(values) - set(defaults))
    assert not unknown, f'{CONFIGS[node].name}: not parameters of {node}: {unknown}'
    drive = sorted(set(values) & set(DRIVE_VALUES.get(node, {})))
    assert not drive, (f'{CONFIGS[node].name} sets {drive}: drive values come from the drive '
                       'profile (pmsm_common/profiles), not from a parameter file')
    for name, v in values.items():
        d = defaults[name]
        assert _ros_type(v) == _ros_type(d), (
            f'{node}.{name}: {v!r} reads as {_ros_type(v)}, the parameter is {_ros_type(d)}')
        pset[name].validate(v)
        if (node, name) in OVERRIDES:
            assert v != d, f'{node}.{name}: listed as an override but equals the default'
        else:
            assert v == d, f'{node}.{name}: the file says {v!r}, the node defaults to {d!r}'
    missing = sorted(set(defaults) - set(values) - {n for (m, n) in NOT_IN_FILE if m == node}
                     - set(DRIVE_VALUES.get(node, {})))
    assert not missing, f'{CONFIGS[node].name} leaves out {missing}'
    for (m, n) in NOT_IN_FILE:
        if m == node:
            assert n in defaults and n not in values, f'{node}.{n}: NOT_IN_FILE is stale'


@pytest.mark.parametrize('node', sorted(DRIVE_VALUES))
def test_drive_values_default_to_the_drive_profile(node):
    from pmsm_common.drive import DRIVE

    pset = _params(MODULES[node])
    assert pset is not None, f'{MODULES[node]} has no PARAMS'
    defaults = pset.defaults()
    for name, of in DRIVE_VALUES[node].items():
        assert name in defaults, f'{node}.{name}: DRIVE_VALUES is stale'
        assert defaults[name] == pytest.approx(of(DRIVE), rel=1e-12), (
            f'{node}.{name} defaults to {defaults[name]!r}, the drive profile says {of(DRIVE)!r}')


@pytest.mark.parametrize('node', sorted(MODULES))
def test_every_node_with_params_has_a_config_file(node):
    if _params(MODULES[node]) is None:
        pytest.skip(f'{MODULES[node]} has no module-level PARAMS yet')
    assert node in CONFIGS or node in NO_CONFIG, (
        f'{node}: no config/{node}.yaml (write one, or list it in NO_CONFIG with the reason)')


def test_graph_common_parameters_are_the_node_defaults():
    """``graph.common`` (given to every node first) holds only values its nodes default to."""
    doc = yaml.safe_load((SRC / 'pmsm_bringup' / 'config' / 'graph.yaml').read_text())
    common = _flatten(doc['graph'].get('common') or {})
    drive = {n for names in DRIVE_VALUES.values() for n in names}
    assert not set(common) & drive, 'graph.common sets a drive value (the profile holds them)'
    for name, v in common.items():
        users = {node: pset for node, module in MODULES.items()
                 if (pset := _params(module)) is not None and name in pset}
        assert users, f'graph.common.{name}: no node declares it'
        for node, pset in users.items():
            d = pset.defaults()[name]
            assert _ros_type(v) == _ros_type(d) and v == d, (
                f'graph.common.{name} = {v!r}, but {node} defaults to {d!r}')


@pytest.mark.parametrize('name', __import__('pmsm_common.drive').drive.profile_names())
def test_profile_wildcard_files_are_current(name):
    from pmsm_common.drive import load_profile, wildcard_params_text
    path = SRC / 'pmsm_bringup' / 'config' / 'profiles' / f'{name}.yaml'
    assert path.is_file(), f'{path} missing: write it with pmsm_common.drive.wildcard_params_text'
    assert path.read_text() == wildcard_params_text(load_profile(name)), (
        f'{path.name} is stale: regenerate it from the profile')


@pytest.mark.parametrize('profile', ['usb6008', 'fast_daq'])
def test_every_node_follows_the_active_profile(profile):
    """Under ``PMSM_PROFILE=<profile>`` every node defaults to that profile's values, and the
    names it declares agree with the profile's wildcard parameter file."""
    import json
    import os
    import subprocess
    import sys

    mods = {n: MODULES[n] for n in DRIVE_VALUES}
    code = (
        'import json, importlib, sys\n'
        'from pmsm_common.params import ParamSet\n'
        'out = {}\n'
        f'for n, m in {mods!r}.items():\n'
        '    out[n] = importlib.import_module(m).PARAMS.defaults()\n'
        'print(json.dumps(out))\n')
    env = dict(os.environ, PMSM_PROFILE=profile)
    r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    from pmsm_common.drive import load_profile, node_parameters
    usb = load_profile(profile)
    wild = node_parameters(usb)
    for node, values in DRIVE_VALUES.items():
        for name, of in values.items():
            assert got[node][name] == pytest.approx(of(usb), rel=1e-12), (node, name)
        for name, v in got[node].items():
            if name in wild:
                assert v == pytest.approx(wild[name], rel=1e-12), (
                    f'{node}.{name} = {v!r} under {profile}, the wildcard file says '
                    f'{wild[name]!r}')
