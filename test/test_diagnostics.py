"""/diagnostics: every node of the graph reports its health there (pmsm_common.ros_diagnostics),
real nodes in-process on a private context."""

from __future__ import annotations

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from pmsm_common.ros_diagnostics import (
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    ERROR,
    OK,
    WARN,
    Diagnostics,
    diagnostic_values,
    level_of,
)
from rclpy.parameter import Parameter

NS = '/pmsm'


class Listener:
    def __init__(self, ros) -> None:
        self.node = ros.node('diag_listener')
        self.seen: dict[str, list] = {}
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on,
                                      DIAGNOSTICS_QOS)

    def _on(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            self.seen.setdefault(st.name, []).append(st)

    def last(self, name: str):
        return self.seen.get(name, [None])[-1]


def test_helper_levels_values_and_a_failing_callback(ros):
    lis = Listener(ros)
    node = ros.node('diag_subject', namespace=NS)
    state = {'level': WARN, 'fail': False}

    def status():
        if state['fail']:
            raise RuntimeError('broken')
        return state['level'], 'the message', {'x': 0.1, 'ok': True, 'n': 3}

    diag = Diagnostics(node, status, period=0.05)
    name = f'{NS}/diag_subject'
    assert ros.spin_until(lambda: lis.last(name) is not None, 10.0)
    st = lis.last(name)
    assert level_of(st.level) == WARN and st.message == 'the message'
    assert diagnostic_values(st) == {'x': '0.1', 'ok': 'true', 'n': '3'}
    state['fail'] = True
    assert ros.spin_until(lambda: level_of(lis.last(name).level) == ERROR, 5.0)
    assert 'broken' in lis.last(name).message
    assert diag.published >= 2
    with pytest.raises(ValueError, match='period'):
        Diagnostics(node, status, period=-1.0)


def _nodes(ros, tmp_path):
    from pmsm_acs_tuner.acs_tuner_node import AcsTunerNode
    from pmsm_bags.recorder_node import RecorderNode
    from pmsm_controller.fstpid_controller_node import FstpidController
    from pmsm_daq_bridge.daq_bridge_node import DaqBridgeNode
    from pmsm_daq_bridge.sim_plant_node import SimPlantNode
    from pmsm_identification.identification_node import IdentificationNode

    kw = {'context': ros.context, 'namespace': NS}
    return {
        'sim_plant': ros.add(SimPlantNode(**kw)),
        'daq_bridge': ros.add(DaqBridgeNode(**kw, parameter_overrides=[
            Parameter('backend', value='fake')])),
        'fstpid_controller': ros.add(FstpidController(**kw)),
        'acs_tuner': ros.add(AcsTunerNode(**kw)),
        'recorder': ros.add(RecorderNode(**kw, parameter_overrides=[
            Parameter('output', value=str(tmp_path / 'bag'))])),
        'identification': ros.add(IdentificationNode(**kw)),
    }


def test_every_node_publishes_its_health(ros, tmp_path):
    lis = Listener(ros)
    nodes = _nodes(ros, tmp_path)
    try:
        names = [f'{NS}/{n}' for n in nodes]
        assert ros.spin_until(lambda: all(lis.last(n) is not None for n in names), 15.0), (
            sorted(lis.seen))
        plant = diagnostic_values(lis.last(f'{NS}/sim_plant'))
        assert 'samples' in plant and 'watchdog_zero' in plant   # its ~/status, on /diagnostics
        assert 'periods' in diagnostic_values(lis.last(f'{NS}/daq_bridge'))   # deadlines
        ctl = lis.last(f'{NS}/fstpid_controller')
        assert {'mode', 'stale', 'held', 'kp', 'ki', 'kd'} <= set(diagnostic_values(ctl))
        assert lis.last(f'{NS}/acs_tuner').message == 'no tune yet'
        rec = diagnostic_values(lis.last(f'{NS}/recorder'))
        assert rec['messages_dropped'] == '0' and int(rec['disk_free_bytes']) > 0
        ident = lis.last(f'{NS}/identification')
        assert level_of(ident.level) == OK
        assert diagnostic_values(ident)['last_identification'] == 'none'
    finally:
        nodes['recorder'].close()
