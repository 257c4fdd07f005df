"""`pmsm call` and `pmsm param` against a real fstpid_controller process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

PMSM = str(Path(sys.executable).parent / 'pmsm')


def _pmsm(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([PMSM, *args], capture_output=True, text=True, timeout=timeout)


def test_param_and_call_on_a_running_controller(procs):
    ctl = procs.start(['fstpid_controller', '--ros-args', '-r', '__ns:=/pmsm'])
    r = _pmsm('param', 'get', 'fstpid_controller', 'kp', 'mode', '--timeout', '30')
    assert r.returncode == 0, r.stderr + ctl.output()
    before = json.loads(r.stdout)
    assert set(before) == {'kp', 'mode'} and isinstance(before['kp'], float)

    r = _pmsm('param', 'set', 'fstpid_controller', 'kp:=0.25', 'ki:=3', 'kd:=0.0005')
    assert r.returncode == 0, r.stderr
    got = json.loads(_pmsm('param', 'get', 'fstpid_controller', 'kp', 'ki', 'kd').stdout)
    assert got == {'kp': 0.25, 'ki': 3.0, 'kd': 0.0005}

    # A refused atomic set changes nothing and prints the node's reason.
    r = _pmsm('param', 'set', 'fstpid_controller', 'kp:=0.5', 'ki:=-1')
    assert r.returncode == 1 and 'refused' in r.stderr and 'Traceback' not in r.stderr
    got = json.loads(_pmsm('param', 'get', 'fstpid_controller', 'kp', 'ki').stdout)
    assert got == {'kp': 0.25, 'ki': 3.0}

    r = _pmsm('call', 'fstpid_controller/reset')
    assert r.returncode == 0 and r.stdout.strip(), r.stderr


def test_bad_arguments_and_absent_services_are_clear(procs):
    r = _pmsm('param', 'set', 'fstpid_controller', 'kp=1')
    assert r.returncode == 2 and 'name:=value' in r.stderr
    r = _pmsm('call', 'no_such_node/tune', '--timeout', '1')
    assert r.returncode == 2 and '/pmsm/no_such_node/tune' in r.stderr
    assert 'Traceback' not in r.stderr
