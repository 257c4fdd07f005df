"""A node's start imports neither numba nor scipy's large subpackages: they load at their first
use (pmsm_common.jit, pmsm_common.deferred), after the node is in the graph. Each node module
is imported in a fresh process and its modules listed."""

from __future__ import annotations

import subprocess
import sys

import pytest

NODE_MODULES = [
    'pmsm_daq_bridge.sim_plant_node', 'pmsm_daq_bridge.daq_bridge_node',
    'pmsm_controller.fstpid_controller_node', 'pmsm_identification.identification_node',
    'pmsm_acs_tuner.acs_tuner_node', 'pmsm_bags.recorder_node', 'pmsm_bags.replay_node',
    'pmsm_bringup.composed_loop_node',
]
HEAVY = ('numba', 'scipy.signal', 'scipy.optimize', 'scipy.linalg', 'scipy.stats', 'control',
         'matplotlib')
CODE = '''
import sys
import {module}
loaded = [n for n in {heavy!r} if type(sys.modules.get(n)).__name__ == 'module']
print(' '.join(loaded) or '-')
'''


@pytest.mark.parametrize('module', NODE_MODULES)
def test_a_node_module_imports_no_heavy_module(module):
    r = subprocess.run([sys.executable, '-c', CODE.format(module=module, heavy=HEAVY)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ['-'], f'{module} imports {r.stdout.strip()} at start'
