"""The test command runs inside a private network namespace that holds only loopback."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_suite_runs_in_loopback_only_namespace():
    assert os.environ.get('PMSM_IN_NETNS') == '1', 'run the suite through scripts/isolated'
    assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
    assert 0 <= int(os.environ['ROS_DOMAIN_ID']) <= 232
    assert _links() == ['lo']
    out = subprocess.run(['ip', '-o', 'link', 'show', 'lo'], capture_output=True, text=True)
    assert ',UP' in out.stdout or '<UP' in out.stdout or 'LOWER_UP' in out.stdout


def _links(prefix: list[str] | None = None, env: dict | None = None) -> list[str]:
    """Interface names of the current network namespace (netlink, not sysfs)."""
    r = subprocess.run([*(prefix or []), 'ip', '-o', 'link', 'show'], capture_output=True,
                       text=True, env=env, timeout=30, check=True)
    return sorted(line.split(':')[1].strip().split('@')[0] for line in r.stdout.splitlines())


def test_isolated_script_makes_a_fresh_namespace():
    """Outside an existing namespace the script unshares; inside, it only sets variables."""
    env = {k: v for k, v in os.environ.items() if k not in ('PMSM_IN_NETNS', 'ROS_DOMAIN_ID')}
    iso = [str(ROOT / 'scripts' / 'isolated')]
    assert _links(iso, env) == ['lo']
    r = subprocess.run([*iso, 'sh', '-c', 'echo "domain=$ROS_DOMAIN_ID range='
                        '$ROS_AUTOMATIC_DISCOVERY_RANGE ament=$AMENT_PREFIX_PATH"'],
                       capture_output=True, text=True, env=env, timeout=30)
    assert r.returncode == 0, r.stderr
    assert 'range=LOCALHOST' in r.stdout
    assert 'ament=' in r.stdout and '.venv' in r.stdout


def test_isolated_without_command_is_usage_error():
    r = subprocess.run([str(ROOT / 'scripts' / 'isolated')], capture_output=True, text=True)
    assert r.returncode == 2 and 'usage' in r.stderr
