"""ExclusiveTopic: allowed publishers, foreign ones, the lines said on change."""

from __future__ import annotations

from pmsm_common.exclusive import Endpoint, ExclusiveTopic, describe, qualify


def gid(host: int, pid: int) -> bytes:
    # Fast DDS: vendor, host id, the pid's low 16 bits, 2 more bytes, then the entity
    return (bytes([1, 15]) + host.to_bytes(2, 'big') + pid.to_bytes(2, 'little') + b'\x75\xfd'
            + bytes(16))


def test_qualify():
    assert qualify('fstpid_controller', '/pmsm') == '/pmsm/fstpid_controller'
    assert qualify('/x/y', '/pmsm') == '/x/y' and qualify('a', '/') == '/a'


def test_conflict_begins_changes_and_ends_once_each():
    g = ExclusiveTopic('voltage_command', ['fstpid_controller', 'identification'],
                       own='/pmsm/sim_plant', namespace='/pmsm')
    ours = [Endpoint('/pmsm/fstpid_controller', gid(1, 10)),
            Endpoint('/pmsm/identification', gid(1, 11)), Endpoint('/pmsm/sim_plant')]
    assert g.update(ours) is None and not g.conflict
    rogue = Endpoint('/lab/other_controller', gid(0x2a2b, 4242))
    line = g.update([*ours, rogue])
    assert g.conflict and g.conflicts == 1
    assert '/lab/other_controller (host 2a2b, pid 4242)' in line
    assert g.update([*ours, rogue]) is None                 # said once
    assert 'now' in g.update([*ours, Endpoint('/lab/third', gid(3, 1))])
    assert 'gone' in g.update(ours) and not g.conflict and g.status() == 'none'


def test_an_empty_list_checks_nothing():
    g = ExclusiveTopic('speed', [], own='/pmsm/fstpid_controller', namespace='/pmsm')
    assert g.update([Endpoint('/anyone')]) is None and not g.conflict
    assert g.status() == 'not checked'
    assert describe(Endpoint('/n')) == '/n (host ?, pid ?)'


UNKNOWN = '_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_'


def test_a_publisher_of_an_unknown_node_is_held_until_known():
    g = ExclusiveTopic('voltage_command', ['fstpid_controller'], own='/pmsm/sim_plant',
                       namespace='/pmsm')
    ours = [Endpoint('/pmsm/fstpid_controller', gid(1, 10))]
    # the allowed controller, discovered before its node's name: held, said quietly
    line = g.update([Endpoint(UNKNOWN, gid(1, 10))])
    assert g.conflict and not g.named and g.conflicts == 0 and 'not known yet' in line
    assert 'allowed node' in g.update(ours) and not g.conflict
    # a rogue: held while unknown, then named (one conflict), then gone
    g.update([*ours, Endpoint(UNKNOWN, gid(2, 99))])
    assert g.conflict and not g.named
    line = g.update([*ours, Endpoint('/pmsm/rogue', gid(2, 99))])
    assert g.named and g.conflicts == 1 and 'foreign publisher /pmsm/rogue' in line
    assert 'gone' in g.update(ours) and not g.conflict and g.conflicts == 1


def test_two_processes_with_an_allowed_name_are_a_conflict():
    # a second graph with the same names on the domain (two benches opted in to one network)
    dead: set[int] = {77}
    g = ExclusiveTopic('voltage_command', ['fstpid_controller'], own='/pmsm/sim_plant',
                       namespace='/pmsm', host_id='0001', alive=lambda pid: pid not in dead)
    ours = Endpoint('/pmsm/fstpid_controller', gid(1, 10))
    theirs = Endpoint('/pmsm/fstpid_controller', gid(2, 10))     # another host
    assert g.update([ours]) is None and not g.conflict
    line = g.update([ours, theirs])
    assert g.named and g.conflicts == 1 and 'more than one process publishes as' in line
    assert set(g.foreign) == {ours, theirs}              # this side cannot tell which is its own
    assert 'gone' in g.update([ours])
    # a killed controller's participant on this host, announced until its lease ends, beside
    # its restarted successor: not a conflict while its process is gone
    leftover = Endpoint('/pmsm/fstpid_controller', gid(1, 77))
    assert g.update([ours, leftover]) is None and not g.conflict
    dead.clear()                                         # a live second process: a conflict
    assert 'more than one process' in g.update([ours, leftover])


def test_pid16_alive_sees_live_processes_not_zombies():
    import os
    import subprocess
    import sys

    from pmsm_common.exclusive import pid16_alive

    assert pid16_alive(os.getpid() & 0xFFFF)
    p = subprocess.Popen([sys.executable, '-c', 'pass'])
    while True:                      # exited, not reaped: a zombie until wait()
        with open(f'/proc/{p.pid}/stat', 'rb') as f:
            if f.read().rsplit(b')', 1)[1].split()[0] == b'Z':
                break
    assert not pid16_alive(p.pid & 0xFFFF) or any(
        int(d) & 0xFFFF == p.pid & 0xFFFF and int(d) != p.pid
        for d in os.listdir('/proc') if d.isdigit())
    p.wait()
