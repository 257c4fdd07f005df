"""The SROS2 policy of the graph: current, well formed (the policy format 0.2.0), and holding
the properties that keep the motor safe (doc/safety.md).

The file was also checked by hand against SROS2's own schemas (policy.xsd, and the permissions
its permissions.xsl makes from it against the DDS Security permissions.xsd); those files are
not part of this workspace, so the checks here are structural.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from pmsm_bringup.graph import load_graph_config
from pmsm_bringup.security_policy import ENCLAVES, policy_xml

CONFIG = Path(__file__).resolve().parents[1] / 'config'
POLICY = CONFIG / 'security' / 'policy.xml'


def _rules() -> dict[tuple[str, str], dict[str, set[str]]]:
    """(enclave, node) -> {'publish'|'subscribe'|'reply'|'request': absolute names}."""
    root = ET.parse(POLICY).getroot()
    assert root.tag == 'policy' and root.get('version') == '0.2.0'
    out = {}
    (enclaves,) = root
    assert enclaves.tag == 'enclaves'
    for enc in enclaves:
        assert enc.tag == 'enclave' and enc.get('path', '').startswith('/pmsm/')
        for profiles in enc:
            assert profiles.tag == 'profiles'
            for prof in profiles:
                assert prof.tag == 'profile' and prof.get('ns') == '/pmsm'
                node = prof.get('node')
                got: dict[str, set[str]] = {}
                for group in prof:
                    assert group.tag in ('topics', 'services'), group.tag
                    (attr, value), = group.attrib.items()
                    assert value in ('ALLOW', 'DENY')
                    want = 'topic' if group.tag == 'topics' else 'service'
                    for item in group:
                        assert item.tag == want and item.text
                        name = item.text
                        if name.startswith('~/'):
                            name = f'/pmsm/{node}/{name[2:]}'
                        elif not name.startswith('/'):
                            name = f'/pmsm/{name}'
                        got.setdefault(attr, set()).add(name)
                out[(enc.get('path'), node)] = got
    return out


def test_policy_file_is_current():
    assert POLICY.read_text() == policy_xml(), \
        'run: python -m pmsm_bringup.security_policy > config/security/policy.xml'


def test_one_enclave_per_graph_node():
    cfg = load_graph_config(CONFIG / 'graph.yaml')
    names = {n for n in cfg.nodes} | {'recorder', 'view'}
    assert names <= set(ENCLAVES), sorted(names - set(ENCLAVES))


def _who(rules, attr: str, name: str) -> set[str]:
    return {node for (_, node), r in rules.items() if name in r.get(attr, set())}


def test_only_the_controller_and_the_experiment_command_the_drive():
    rules = _rules()
    assert _who(rules, 'publish', '/pmsm/voltage_command') == {'fstpid_controller',
                                                             'identification_loop'}
    assert _who(rules, 'publish', '/pmsm/speed') == {'sim_plant', 'daq_bridge'}
    assert _who(rules, 'subscribe', '/pmsm/voltage_command') >= {'sim_plant', 'daq_bridge'}


def test_only_the_graph_sets_the_controllers_gains():
    rules = _rules()
    for svc, extra in (('set_parameters', {'drift_watch'}), ('set_parameters_atomically', set())):
        # the drift watch sets the mode off on a fault, never the gains' atomic set
        callers = _who(rules, 'request', f'/pmsm/fstpid_controller/{svc}')
        assert callers == {'acs_tuner', 'identification', 'operator', *extra}, callers
    assert _who(rules, 'reply', '/pmsm/fstpid_controller/set_parameters') == {
        'fstpid_controller'}
