"""Node names of the running graph, through real processes (``pmsm launch``).

Every process gets ``-r __node:=<name>`` (as launch_ros passes it too), which renames every
node in the process: no two nodes of the graph may share a name under it, and a node's
parameter service must answer for that node alone. The launcher's own readiness node leaves
the graph once the graph is ready.
"""

from __future__ import annotations

import collections

import pytest

pytestmark = [pytest.mark.graph, pytest.mark.slow]


def test_no_two_nodes_share_a_name_and_the_launcher_leaves(procs, ros, tmp_path):
    from rcl_interfaces.srv import ListParameters

    p = procs.start(['pmsm', 'launch', '--record', str(tmp_path / 'bag'), '--view', '--set',
                     'view.port=0', '--log-dir', str(tmp_path / 'logs')])
    assert p.wait_for(r'graph ready', 120), p.output()
    probe = ros.node('names_probe')

    def names():
        return [(ns.rstrip('/') or '/', n) for n, ns in probe.get_node_names_and_namespaces()]

    expected = {'sim_plant', 'fstpid_controller', 'identification', 'identification_loop',
                'acs_tuner', 'recorder', 'view'}
    # the graph is discovered and the launcher's helper node pmsm_cli_<pid> has left
    assert ros.spin_until(lambda: expected <= {n for ns, n in names() if ns == '/pmsm'}
                          and not any(n.startswith('pmsm_cli_') for _, n in names()), 20.0), \
        names()
    dup = [k for k, c in collections.Counter(names()).items() if c > 1]
    assert dup == [], names()
    # /pmsm/identification answers as the identification node, every time
    cli = probe.create_client(ListParameters, '/pmsm/identification/list_parameters')
    for _ in range(4):
        res = ros.call(cli, ListParameters.Request(), timeout=10.0)
        assert res is not None and 'model_path' in res.result.names
    assert p.popen.poll() is None
    assert p.stop(20) == 0, p.output()
