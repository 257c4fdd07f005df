"""~/status of both plant-side nodes computes its I/O statistics outside the lock the loop
thread takes each period (the statistics of a 1 s window at 1 kHz are ~0.1-0.5 ms of work)."""

from __future__ import annotations

import threading

import pytest
from pmsm_daq_bridge.daq_bridge_node import DaqBridgeNode
from pmsm_daq_bridge.sim_plant_node import SimPlantNode
from rclpy.parameter import Parameter

from pmsm_daq_bridge import io_stats


@pytest.mark.parametrize('kind', ['sim_plant', 'daq_bridge'])
def test_status_statistics_run_outside_the_loop_lock(ros, monkeypatch, kind):
    params = {'status_period': 0.05}
    if kind == 'daq_bridge':
        params.update(backend='fake', rate_hz=200.0)
        cls = DaqBridgeNode
    else:
        params.update(clock='wall', wall_loop='thread')
        cls = SimPlantNode
    over = [Parameter(k, value=v) for k, v in params.items()]
    node = ros.add(cls(context=ros.context, namespace='/pmsm', parameter_overrides=over))
    free: list[bool] = []
    summary = io_stats.IoSnapshot.summary

    def checked(self):
        # another thread (as the loop thread) must get the node's lock meanwhile
        got: list[bool] = []

        def take() -> None:
            ok = node._lock.acquire(timeout=1.0)
            got.append(ok)
            if ok:
                node._lock.release()

        t = threading.Thread(target=take)
        t.start()
        t.join()
        free.append(got == [True])
        return summary(self)

    monkeypatch.setattr(io_stats.IoSnapshot, 'summary', checked)
    assert ros.spin_until(lambda: len(free) >= 3, 10.0)
    assert all(free)
