"""Every library pinned in requirements.txt is imported by the workspace (tools are named with
what uses them): a pin nobody imports is a dependency nobody maintains."""

from __future__ import annotations

import ast
import re
from importlib.metadata import packages_distributions
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Pinned for what runs them, not imported: command-line tools, plugins, build back ends and
# dependencies a wheel does not declare.
TOOLS = {
    'pytest': 'the test runner',
    'pytest-xdist': "make test's two workers (pytest -n, a plugin)",
    'execnet': "pytest-xdist's worker transport, pinned with it",
    'ruff': 'the linter (make lint, test_lint)',
    'colcon-core': 'make colcon, test_colcon', 'colcon-bash': 'install/setup.bash',
    'colcon-ros': 'colcon: ament_python packages',
    'colcon-python-setup-py': 'colcon: setup.py packages',
    'setuptools': "the packages' build back end",
    'networkx': 'scikit-fuzzy.control needs it (not declared by the wheel)',
    'gymnasium': "gym-electric-motor's base, pinned with it (used through it in "
                 'test_physical.py and bench_physical.py)',
    'zstandard': 'mcap: zstd chunks', 'lz4': 'mcap: lz4 chunks',
    'ros-jazzy-rclpy': 'rclpy and its middleware',
    'ros-jazzy-common-interfaces': 'the message packages (std_msgs, sensor_msgs, ...)',
    'ros-jazzy-std-srvs': 'std_srvs',
}


def _pins() -> list[str]:
    out = []
    for line in (ROOT / 'requirements.txt').read_text().splitlines():
        line = line.split('#')[0].strip()
        if line:
            out.append(re.split(r'[\[=<>~!]', line)[0].strip().lower())
    return out


def _imported() -> set[str]:
    names = set()
    files = [ROOT / 'conftest.py', *ROOT.glob('src/**/*.py'), *ROOT.glob('test/*.py'),
             *ROOT.glob('bench/*.py'), *ROOT.glob('scripts/*.py')]
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            if isinstance(node, ast.Import):
                names.update(a.name.split('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split('.')[0])
    return names


def test_every_pinned_library_is_imported():
    dists: dict[str, set[str]] = {}
    for mod, ds in packages_distributions().items():
        for d in ds:
            dists.setdefault(d.lower().replace('_', '-'), set()).add(mod)
    imported = _imported()
    unused = []
    for pin in _pins():
        if pin in TOOLS:
            continue
        mods = dists.get(pin.replace('_', '-'), set())
        assert mods, f'{pin} is pinned but not installed'
        if not mods & imported:
            unused.append(f'{pin} (provides {sorted(mods)})')
    assert not unused, ('pinned in requirements.txt but never imported: use them or drop '
                        'them: ' + ', '.join(unused))
