"""Two graphs on one network: a whole loop (plant, controller, probes) on each of two hosts
joined by a veth, on the same ROS domain (the machine's own: both hosts share /etc/machine-id).

Run by ``test/test_two_graphs.py`` as ``unshare -m python test/two_graphs_driver.py OUT.json``
inside the test's own private network namespace (hosts as in ``two_hosts_driver``). Each
node's environment is what ``pmsm`` gives the graph (:func:`pmsm_common.dds.private_graph`):

* ``private`` (the default): localhost discovery: the two graphs must not see each other;
* ``network`` (``pmsm launch --network``): subnet discovery: each graph sees the other's
  plant and controller under the very same names; each plant must go to 0 V and each
  controller stale, and say so.

OUT.json holds, per mode, the probes' rows of each host, the node logs and the times.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from two_hosts_driver import (  # noqa: E402
    Host,
    make_hosts,
    read_rows,
    remove_hosts,
    stop_all,
    wait_rows,
)

RATE = 200.0          # Hz: low CPU on a shared 2-core machine (four loop processes)
RUN_S = 2.5           # s recorded once both loops run (private) or after both conflicts
DISCOVERY_S = 30.0    # s: how long the network mode may take to find the other graph


class GraphHost(Host):
    """A host whose processes get the graph environment of ``pmsm`` (private or network)."""

    def __init__(self, ns: str, work: Path, network: bool) -> None:
        super().__init__(ns, work)
        from pmsm_common.dds import DOMAIN_ENV, RANGE_ENV, private_graph

        env = {k: v for k, v in os.environ.items() if k not in (DOMAIN_ENV, RANGE_ENV)}
        self.line = private_graph(network=network, env=env)
        self.env = {DOMAIN_ENV: env[DOMAIN_ENV], RANGE_ENV: env[RANGE_ENV]}
        self.prefix = f'{ns}_'

    def log(self, tag: str) -> str:
        return (self.work / f'{self.prefix}{tag}.log').read_text(errors='replace')


def run_mode(mode: str, work: Path) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    hosts = [GraphHost(ns, work, network=mode == 'network') for ns in ('pmsm_a', 'pmsm_b')]
    out: dict = {'line': hosts[0].line, 'env': hosts[0].env,
                 'wall_offset': time.time() - time.monotonic()}
    try:
        probes = {}
        for h in hosts:
            h.node('sim_plant', 'clock:=wall', f'rate_hz:={RATE}')
            h.node('fstpid_controller', 'mode:=pid', 'state_decimation:=1', f'rate_hz:={RATE}')
            probes[h.ns] = (h.probe('plant'), h.probe('controller'))

        def running(rows) -> bool:
            return sum(1 for r in rows if r[0] == 'applied' and r[2] > 0.0) > 2 * RATE

        if mode == 'private':
            out['running'] = {h.ns: wait_rows(probes[h.ns][0], running, 60.0) for h in hosts}
        else:
            # the graphs find each other at start-up, and both plants hold 0 V from then on:
            # a wait for running loops would only time out (twice 60 s)
            def both_conflict(_rows) -> bool:
                return all('conflict on /pmsm/voltage_command' in h.log('sim_plant')
                           for h in hosts)

            out['conflicts'] = wait_rows(probes['pmsm_a'][0], both_conflict, DISCOVERY_S)
        time.sleep(RUN_S)                 # what each loop does meanwhile is the experiment
        out['t_end'] = time.monotonic()
    finally:
        logs = stop_all(hosts)
    out['logs'] = logs
    out['plant_logs'] = {h.ns: h.log('sim_plant') for h in hosts}
    out['controller_logs'] = {h.ns: h.log('fstpid_controller') for h in hosts}
    out['applied'] = {h.ns: [r[1:] for r in read_rows(probes[h.ns][0]) if r[0] == 'applied']
                      for h in hosts}
    return out


def main(out: str) -> int:
    work = Path(out).parent / 'two_graphs_work'
    result: dict = {}
    try:
        make_hosts()
        for mode in ('private', 'network'):
            result[mode] = run_mode(mode, work / mode)
    except Exception as e:  # noqa: BLE001 - reported to the test, which fails on it
        result['error'] = f'{type(e).__name__}: {e}'
    finally:
        remove_hosts()
    Path(out).write_text(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1]))
