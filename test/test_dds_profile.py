"""The workspace's Fast DDS profile: user traffic over UDP, no shared-memory port to stall on.

Fast DDS's shared-memory transport guards each receiving port with a mutex in shared memory;
a process SIGKILLed while holding it leaves it locked, and every publish to that process then
blocks about 1 s (the lock timeout) with the GIL held, stalling the survivor's watchdog. With
the profile no node listens on a shared-memory port, so no publish can wait on a dead peer.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from pmsm_common import ros_runtime

NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def test_profile_is_a_default_participant_profile_with_a_udp_locator_only():
    root = ET.parse(ros_runtime.DDS_PROFILE).getroot()
    (part,) = root.iter(f'{NS}participant')
    assert part.get('is_default_profile') == 'true'
    (loc_list,) = part.iter(f'{NS}defaultUnicastLocatorList')
    kinds = [child.tag.removeprefix(NS) for loc in loc_list for child in loc]
    assert kinds == ['udpv4']


def test_use_dds_profile_keeps_a_profile_the_user_chose(monkeypatch):
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    assert ros_runtime.use_dds_profile() == str(ros_runtime.DDS_PROFILE)
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '')      # empty: not a choice
    assert ros_runtime.use_dds_profile() == str(ros_runtime.DDS_PROFILE)
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/somewhere/mine.xml')
    assert ros_runtime.use_dds_profile() == '/somewhere/mine.xml'


def test_isolated_sets_the_profile():
    if os.environ.get('PMSM_IN_NETNS') != '1':
        pytest.skip('runs inside scripts/isolated')
    assert Path(os.environ['FASTRTPS_DEFAULT_PROFILES_FILE']) == ros_runtime.DDS_PROFILE


def _shm_ports(pid: int) -> set[str]:
    maps = Path(f'/proc/{pid}/maps').read_text()
    return set(re.findall(r'/dev/shm/(fastrtps_port\d+)', maps))


@pytest.mark.graph
def test_graph_nodes_listen_on_no_shared_memory_port(procs):
    # run_node and the controller's main set the profile themselves: start them without it
    env = {'FASTRTPS_DEFAULT_PROFILES_FILE': ''}
    plant = procs.start(['sim_plant', '--ros-args', '-r', '__ns:=/pmsm', '-p', 'clock:=wall',
                         '-p', 'rate_hz:=100.0'], name='sim_plant', env=env)
    ctl = procs.start(['fstpid_controller', '--ros-args', '-r', '__ns:=/pmsm'],
                      name='fstpid_controller', env=env)
    assert plant.wait_for('sim_plant: clock=wall', 30), plant.output()
    assert ctl.wait_for('fstpid_controller ready', 30), ctl.output()
    assert _shm_ports(plant.popen.pid) == set() and _shm_ports(ctl.popen.pid) == set()


def test_private_graph_defaults_and_explicit_choices():
    from pmsm_common.dds import machine_domain_id, private_graph

    d = machine_domain_id()
    assert 1 <= d <= 100 and d == machine_domain_id()
    env: dict = {}
    line = private_graph(env=env)
    assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': str(d)}
    assert 'only this machine' in line and f'ROS domain {d}' in line
    env = {}
    assert 'every host of the subnet' in private_graph(network=True, env=env)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    env = {'ROS_DOMAIN_ID': '42', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    line = private_graph(env=env)
    assert env == {'ROS_DOMAIN_ID': '42', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    assert 'from $ROS_DOMAIN_ID' in line and 'from $ROS_AUTOMATIC_DISCOVERY_RANGE' in line


def test_the_pypi_fast_dds_has_no_security_plugins():
    from pmsm_common.dds import security_available

    assert security_available() is False
