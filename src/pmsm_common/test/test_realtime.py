"""pmsm_common.realtime: requests, their validation, and the refusal path."""

from __future__ import annotations

import errno
import os
import re
import threading
import time

import pytest
from pmsm_common.params import ParamSet
from pmsm_common.realtime import (
    RtReport,
    RtRequest,
    apply_process_logged,
    apply_realtime,
    apply_to_threads,
    current_policy,
    describe,
    process_threads,
    rt_check,
    rt_params,
    spared_threads,
    thread_name,
)


def _in_thread(fn):
    """Run ``fn`` in a fresh thread (a policy or affinity set there stays there)."""
    out = {}

    def run():
        out['value'] = fn()

    t = threading.Thread(target=run)
    t.start()
    t.join(timeout=10.0)
    assert not t.is_alive()
    return out['value']


def test_request_validation():
    assert RtRequest().default
    RtRequest('fifo', 50)
    RtRequest('rr', 1, cpu_affinity=(0,))
    with pytest.raises(ValueError, match='rt.policy'):
        RtRequest('deadline', 1)
    with pytest.raises(ValueError, match='1..99'):
        RtRequest('fifo', 0)
    with pytest.raises(ValueError, match='must be 0'):
        RtRequest('other', 10)
    with pytest.raises(ValueError, match='>= 0'):
        RtRequest(cpu_affinity=(-2,))


def test_from_values_and_params():
    pset = ParamSet(rt_params())
    values = {p.name: p.default for p in pset}
    req = RtRequest.from_values(values)
    assert req == RtRequest() and req.default
    values.update({'rt.policy': 'fifo', 'rt.priority': 80, 'rt.cpu_affinity': [1],
                   'rt.lock_memory': True})
    assert RtRequest.from_values(values) == RtRequest('fifo', 80, True, (1,))
    assert rt_check(values) is None
    values['rt.priority'] = 0
    assert '1..99' in rt_check(values)


def test_default_request_changes_nothing():
    calls = []
    rep = apply_realtime(RtRequest(), setscheduler=lambda *a: calls.append(a),
                         setaffinity=lambda *a: calls.append(a),
                         lock=lambda: calls.append('lock'))
    assert calls == [] and rep.ok
    assert rep.policy == current_policy()[0]
    assert set(rep.cpus) == os.sched_getaffinity(0)


def test_refused_policy_and_memory_are_reported_not_raised():
    def eperm(*_a):
        raise OSError(errno.EPERM, os.strerror(errno.EPERM))

    def enomem():
        raise OSError(errno.ENOMEM, os.strerror(errno.ENOMEM))

    req = RtRequest('fifo', 70, lock_memory=True)
    rep = apply_realtime(req, setscheduler=eperm, lock=enomem)
    assert not rep.ok and len(rep.refusals) == 2
    assert 'EPERM' in rep.refusals[0] and 'CAP_SYS_NICE' in rep.refusals[0]
    assert 'rtprio' in rep.refusals[0] and 'SCHED_OTHER' in rep.refusals[0]
    assert 'ENOMEM' in rep.refusals[1] and 'memlock' in rep.refusals[1]
    assert not rep.memory_locked
    d = rep.as_dict()
    assert d['rt_refused'].count('refused') == 2 and d['rt_memory_locked'] is False
    assert 'asked fifo/70' in describe(req, rep)


def test_cpu_the_machine_does_not_have_is_refused_for_real():
    # a CPU number beyond any this machine has: sched_setaffinity answers EINVAL
    rep = _in_thread(lambda: apply_realtime(RtRequest(cpu_affinity=(4095,))))
    assert len(rep.refusals) == 1 and 'EINVAL' in rep.refusals[0]
    assert set(rep.cpus) == os.sched_getaffinity(0)


def test_affinity_applies_to_the_calling_thread_only():
    cpu = min(os.sched_getaffinity(0))
    rep = _in_thread(lambda: apply_realtime(RtRequest(cpu_affinity=(cpu,))))
    assert rep.ok and rep.cpus == (cpu,)
    assert rep.as_dict()['rt_cpus'] == str(cpu)
    # this (the calling) thread keeps its own CPUs
    assert len(os.sched_getaffinity(0)) >= 1


def test_fifo_in_a_thread_real_or_refused():
    # Whatever this process may do: granted (root, CAP_SYS_NICE) -> the thread reports
    # fifo/10; refused -> one line naming the refusal, and the thread stays as it was.
    rep = _in_thread(lambda: apply_realtime(RtRequest('fifo', 10)))
    assert isinstance(rep, RtReport)
    if rep.ok:
        assert (rep.policy, rep.priority) == ('fifo', 10)
    else:
        assert rep.policy == 'other' and 'refused' in rep.refusals[0]
    assert current_policy()[0] == 'other'


def test_apply_to_threads_sets_each_thread_and_reports_refusals():
    calls = []

    def sched(tid, pol, param):
        if tid == 3:
            raise OSError(errno.EPERM, os.strerror(errno.EPERM))
        if tid == 4:
            raise ProcessLookupError(errno.ESRCH, 'gone')
        calls.append((tid, pol, param.sched_priority))

    n, refusals = apply_to_threads(RtRequest('fifo', 40, cpu_affinity=(0,)), [1, 2, 3, 4],
                                   setscheduler=sched,
                                   setaffinity=lambda tid, cpus: calls.append((tid, cpus)))
    assert n == 2 and len(refusals) == 1 and 'thread 3' in refusals[0] and 'EPERM' in refusals[0]
    assert calls == [(1, os.SCHED_FIFO, 40), (1, {0}), (2, os.SCHED_FIFO, 40), (2, {0})]
    # nothing asked: nothing set
    assert apply_to_threads(RtRequest(), [1], setscheduler=sched,
                            setaffinity=lambda *a: calls.append(a)) == (1, [])
    assert len(calls) == 4
    assert os.getpid() in process_threads() and threading.get_native_id() in process_threads()


def test_the_middlewares_asynchronous_writer_thread_is_left_out():
    # a thread named as Fast DDS names its asynchronous writer (dds.asyn.<n>.<m>; a ROS
    # context of another test in this process can have a real one)
    ready, stop = threading.Event(), threading.Event()
    tid = {}

    def run():
        tid['id'] = threading.get_native_id()
        with open(f'/proc/self/task/{tid["id"]}/comm', 'w') as f:
            f.write('dds.asyn.9.9')
        ready.set()
        stop.wait(10.0)

    t = threading.Thread(target=run)
    t.start()
    try:
        assert ready.wait(5.0)
        assert thread_name(tid['id']) == 'dds.asyn.9.9'
        assert tid['id'] not in process_threads()
        assert tid['id'] in process_threads(())
        assert threading.get_native_id() in process_threads()
        assert 'dds.asyn.9.9' in spared_threads()

        class Log:
            warns: list = []
            infos: list = []
            warn, info = warns.append, infos.append

        apply_process_logged(RtRequest(cpu_affinity=(4095,)), Log)
        assert 'left as they were: ' in Log.infos[0] and 'dds.asyn.9.9' in Log.infos[0]
        assert f'on {len(process_threads())} of' in Log.warns[0], Log.warns
    finally:
        stop.set()
        t.join()
    # join returns when the thread's Python code is done, before the kernel has reaped the
    # task: its /proc entry can outlive join for a moment
    deadline = time.monotonic() + 5.0
    while thread_name(tid['id']) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert thread_name(tid['id']) == ''


def test_apply_process_logged_says_each_kind_of_refusal_once():
    class Log:
        def __init__(self):
            self.warns, self.infos = [], []

        def warn(self, s):
            self.warns.append(s)

        def info(self, s):
            self.infos.append(s)

    stop = threading.Event()
    extra = [threading.Thread(target=stop.wait) for _ in range(3)]
    for t in extra:
        t.start()
    try:
        log = Log()
        # a CPU this machine does not have: every thread refuses it, with the same reason
        n = apply_process_logged(RtRequest(cpu_affinity=(4095,)), log)
        assert n == 0 and len(log.warns) == 1, log.warns
        assert 'EINVAL' in log.warns[0] and 'thread ' not in log.warns[0].split('(')[0]
        m = re.search(r'on (\d+) of (\d+) threads', log.warns[0])
        assert m and m[1] == m[2] and int(m[1]) >= 4, log.warns
        assert log.infos == ['rt.threads process: other/0, cpus=[4095] on 0 threads of the '
                             'process']
        # nothing asked: nothing applied, nothing said
        log = Log()
        assert apply_process_logged(RtRequest(), log) is None
        assert log.warns == log.infos == []
    finally:
        stop.set()
        for t in extra:
            t.join()
