"""The graph's SROS2 access-control policy (config/security/policy.xml), written from here.

One enclave per node under ``/pmsm``; what each may publish, subscribe, serve and call. The
properties that keep the motor safe on a ROS install whose Fast DDS has DDS Security:

* only the controller and the identification's experiment node publish ``voltage_command``;
* only the plant side (``sim_plant``, ``daq_bridge``) publishes ``speed``;
* the controller's parameter services (its gains and mode) answer only the tuner, the
  identification, the drift watch (``set_parameters``: its mode off on a fault) and the
  operator's enclave (``/pmsm/operator``: ``pmsm param``, ``ros2 param``,
  ``pmsm experiment``), which also sends the speed reference and the load.

``python -m pmsm_bringup.security_policy > config/security/policy.xml`` writes the file; a test
checks that the file is current and that it holds these properties. doc/safety.md says how to
turn it into a keystore and signed permissions (``ros2 security generate_artifacts``).
"""

from __future__ import annotations

import sys
from xml.sax.saxutils import escape

__all__ = ['ENCLAVES', 'PARAM_SERVICES', 'policy_xml']

PARAM_SERVICES = ('describe_parameters', 'get_parameter_types', 'get_parameters',
                  'get_type_description', 'list_parameters', 'set_parameters',
                  'set_parameters_atomically')
"""The parameter services every rclpy node serves (``~/<name>``)."""

_COMMON_PUB = ('/rosout', '/parameter_events', '/diagnostics')
_COMMON_SUB = ('/parameter_events', '/clock')
_OPERATED = ('sim_plant', 'daq_bridge', 'fstpid_controller', 'identification', 'acs_tuner')
_RECORDED = ('speed', 'voltage_command', 'speed_reference', 'load_torque',
             'sim_plant/applied_voltage', 'sim_plant/applied_load', 'daq_bridge/applied_voltage',
             'fstpid_controller/state', 'sim_plant/status', 'daq_bridge/status',
             'acs_tuner/progress', 'drift_watch/events', 'identification/result',
             '/clock', '/parameter_events', '/diagnostics')


def _params_of(*nodes: str) -> tuple[str, ...]:
    return tuple(f'{n}/{s}' for n in nodes for s in PARAM_SERVICES)


# enclave -> [(node, {'publish': [...], 'subscribe': [...], 'reply': [...], 'request': [...]})]
ENCLAVES: dict[str, list[tuple[str, dict[str, tuple[str, ...]]]]] = {
    'sim_plant': [('sim_plant', {
        'publish': ('speed', '~/applied_voltage', '~/applied_load', '~/status', '/clock'),
        'subscribe': ('voltage_command', 'load_torque'),
        'reply': ('~/reset',)})],
    'daq_bridge': [('daq_bridge', {
        'publish': ('speed', '~/applied_voltage', '~/status'),
        'subscribe': ('voltage_command',),
        'reply': ('~/reset',)})],
    'fstpid_controller': [('fstpid_controller', {
        'publish': ('voltage_command', '~/state'),
        'subscribe': ('speed', 'speed_reference', 'voltage_command'),
        'reply': ('~/reset',)})],
    'identification': [
        ('identification', {
            'reply': ('~/identify',),
            'request': (*_params_of('fstpid_controller'), 'sim_plant/reset',
                        'daq_bridge/reset')}),
        ('identification_loop', {'publish': ('voltage_command',), 'subscribe': ('speed',)})],
    'acs_tuner': [('acs_tuner', {
        'publish': ('~/progress',),
        'reply': ('~/tune',),
        'request': _params_of('fstpid_controller')})],
    # the drift watch: the loop's topics in; the tuner's model and ~/tune, and on a fault the
    # controller's mode off (set_parameters, never its gains' atomic set)
    'drift_watch': [('drift_watch', {
        'publish': ('~/events',),
        'subscribe': ('speed', 'voltage_command', 'identification/result'),
        'reply': ('~/rearm',),
        'request': ('acs_tuner/get_parameters', 'acs_tuner/set_parameters_atomically',
                    'acs_tuner/tune', 'fstpid_controller/set_parameters')})],
    'recorder': [('recorder', {'subscribe': _RECORDED})],
    # the view's readers are a node of their own (pmsm_bags.view_node: no executor spins it)
    'view': [('view', {}), ('view_reader', {'subscribe': _RECORDED})],
    'operator': [('operator', {
        'publish': ('speed_reference', 'load_torque'),
        'subscribe': _RECORDED,
        'request': (*_params_of(*_OPERATED), 'sim_plant/reset', 'daq_bridge/reset',
                    'fstpid_controller/reset', 'identification/identify', 'acs_tuner/tune')})],
}
"""Each enclave (``/pmsm/<key>``) and the nodes of its process with their rules."""


def _rules(node: str, rules: dict[str, tuple[str, ...]]) -> list[str]:
    # every node: the rosout and parameter-event topics and its own parameter services
    out = []
    pub = (*_COMMON_PUB, *rules.get('publish', ()))
    sub = (*_COMMON_SUB, *rules.get('subscribe', ()))
    reply = (*(f'~/{s}' for s in PARAM_SERVICES), *rules.get('reply', ()))
    for kind, attr, names in (('topics', 'publish', pub), ('topics', 'subscribe', sub),
                              ('services', 'reply', reply),
                              ('services', 'request', rules.get('request', ()))):
        if not names:
            continue
        item = 'topic' if kind == 'topics' else 'service'
        out.append(f'          <{kind} {attr}="ALLOW">')
        out += [f'            <{item}>{escape(n)}</{item}>' for n in dict.fromkeys(names)]
        out.append(f'          </{kind}>')
    return out


def policy_xml(namespace: str = '/pmsm') -> str:
    """The SROS2 policy (format 0.2.0) of the graph in ``namespace``."""
    ns = '/' + namespace.strip('/')
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<!-- Written by pmsm_bringup.security_policy (do not edit): the graph\'s enclaves',
             '     and what each may publish, subscribe, serve and call (doc/safety.md). -->',
             '<policy version="0.2.0">', '  <enclaves>']
    for enclave, nodes in ENCLAVES.items():
        lines += [f'    <enclave path="{ns}/{enclave}">', '      <profiles>']
        for node, rules in nodes:
            lines.append(f'        <profile ns="{ns}" node="{node}">')
            lines += _rules(node, rules)
            lines.append('        </profile>')
        lines += ['      </profiles>', '    </enclave>']
    lines += ['  </enclaves>', '</policy>', '']
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.stdout.write(policy_xml(*sys.argv[1:2]))
