"""Fault benchmark: how fast a survivor reacts when its peer is SIGKILLed, many times, under load.

``make bench BENCH_ARGS=faults`` (inside scripts/isolated). Two cases, ``PMSM_FAULT_KILLS``
kills each (default 200), at 1 kHz on the wall clock, in namespace ``/fault``:

* **plant killed**: the controller's reaction is its ``no valid speed sample ...: 0 V, stale``
  line (logged right after it published the 0 V), ``stale_timeout`` 0.1 s;
* **controller killed**: the plant's reaction is its ``no valid voltage_command`` line (logged
  in the period it applies 0 V), ``command_timeout`` 0.1 s.

Reaction = the survivor's log stamp (system time) - the kill's time: the system time just
before ``kill``, or for a killed plant the stamp (system time) of its last speed sample when
that is later. The bench process itself can be starved of the CPU between reading the clock
and kill(2) (at a load average of 11, up to 39 ms here: a plant sample stamped that long after
the clock was read), and that delay is not the survivor's. The peer's last message left at
most one period before the kill, so a watchdog that holds reacts within its timeout plus its
own check granularity and the scheduling delay; the goal is every reaction within the
timeout + 20 ms. The controller's ``stale watchdog: checked ...`` line splits a reaction into
the watchdog thread's delay after the deadline and the last sample's way in; the note quotes
it for each reaction over the goal (up to five).

Kills are fast because the next peers are already running: spare plants wait paused (or
spare controllers in mode ``off``), matched on the graph; after a kill the bench releases the
next one through its parameters, waits until the survivor says the loop is back, and starts
another spare. Meanwhile a lockstep experiment (``pmsm experiment --test 1``, namespace
``/pmsm``) runs back to back in the same ROS domain: the test suite's kind of load.

The peers run with the real-time settings (``rt.policy: fifo``, ``rt.priority: 70``) on
every thread of their process (``rt.threads: process``, the default: the middleware's
receive threads and the executor that bring the messages in): the controller's stale
watchdog on its own thread (pmsm_common.watchdog), the plant's command watchdog in its loop
thread (``wall_loop: thread``). Side by side in the same run, as baselines:

* ``PMSM_FAULT_BASELINE_KILLS`` kills of each peer (default 60) with the default settings
  (SCHED_OTHER, the plant's timer loop): what a user gets without real-time permissions;
* ``PMSM_FAULT_SHM_KILLS`` kills of each (default 30) with the default settings and the Fast
  DDS profile of the workspace replaced by an empty one: user traffic over shared memory
  again, as rmw_fastrtps sets it up by default.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from benchkit import ROOT, VENV_BIN, main, node_command, start, stop

NS = '/fault'
TIMEOUT_S = 0.1            # stale_timeout of the controller, command_timeout of the plant
SPARES = 3                 # peers started ahead of their turn
WAIT_S = 10.0              # s, longest wait for a reaction
EMPTY_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles/></dds>
"""
STAMP = r'\[(?:INFO|WARN|ERROR)\] \[(\d+\.\d+)\] \[[^\]]+\]: '
CHECKED = re.compile(STAMP + r'stale watchdog: (checked [^\n]*)')


class Proc:
    """A node process with its output in a file."""

    def __init__(self, exe: str, node: str, params: list[str], log: Path, env: dict) -> None:
        args = node_command(exe, NS, *(a for p in params for a in ('-p', p)), node=node)
        self.node, self.log = node, log
        self.popen = start(args, log, env=env)

    def text(self) -> str:
        return self.log.read_text(errors='replace')

    def stamps(self, message: str) -> list[float]:
        return [float(m[1]) for m in re.finditer(STAMP + re.escape(message), self.text())]

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGKILL)
        self.popen.wait(10)

    def stop(self) -> None:
        stop(self.popen, 15)


class Load:
    """Lockstep experiments back to back (namespace /pmsm) until stopped."""

    def __init__(self, work: Path) -> None:
        self.work, self.runs, self.failed, self._stop = work, 0, 0, threading.Event()
        self.codes: list[int] = []       # the failed runs' exit codes
        self._p: subprocess.Popen | None = None
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            out = self.work / 'run'
            shutil.rmtree(out, ignore_errors=True)
            self._p = subprocess.Popen(
                [str(VENV_BIN / 'pmsm'), 'experiment', '--test', '1', '--controller', 'pid',
                 '--gains', '0.127,6.6,0.00063', '--out', str(self.work), '--name', 'run'],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
            rc = self._p.wait()
            if rc == 0:
                self.runs += 1
            elif not self._stop.is_set():   # the run stop() interrupts is not a failure
                self.failed += 1
                self.codes.append(rc)

    def stop(self) -> None:
        self._stop.set()
        if self._p is not None and self._p.poll() is None:
            os.killpg(self._p.pid, signal.SIGINT)
        self._t.join(60)


class Driver:
    """A helper node: counts the loop's commands and sets the spares' parameters."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        sys.path.insert(0, str(ROOT / 'test'))
        from stress_kit import QOS, ParamClient

        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node('fault_bench', namespace=NS)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self._client = ParamClient
        self._clients: dict = {}
        self.commands = 0
        self.last_stamp = -math.inf     # [s, system time] the newest speed sample's stamp
        self.node.create_subscription(Float64, 'voltage_command', self._count, QOS)
        self.node.create_subscription(JointState, 'speed', self._speed, QOS)

    def _count(self, _msg) -> None:
        self.commands += 1

    def _speed(self, msg) -> None:
        st = msg.header.stamp
        self.last_stamp = max(self.last_stamp, st.sec + 1e-9 * st.nanosec)

    def spin_until(self, pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            self.ex.spin_once(timeout_sec=0.005)
        return bool(pred())

    def prepare(self, node: str) -> None:
        """Make the parameter client of ``node`` now (its services match meanwhile)."""
        self._clients[node] = self._client(self.node, f'{NS}/{node}', self.spin_until)

    def set(self, node: str, values: dict) -> bool:
        c = self._clients.pop(node, None) or self._client(self.node, f'{NS}/{node}',
                                                          self.spin_until)
        # A spare that has just said it is ready may not have matched this client's reply
        # reader yet: its answer is then dropped ("failed to send response (timeout)") though
        # the value was set. Setting the same values again is harmless: ask again, up to 20 s
        # (no answer by then: the caller ends the series).
        res, end = [], time.monotonic() + 20.0
        while not res and time.monotonic() < end:
            try:
                res = c.set(values, timeout=2.0)
            except AssertionError:
                res = []
        for cli in (c.set_cli, c.atomic_cli, c.get_cli):
            self.node.destroy_client(cli)
        return bool(res) and all(r.successful for r in res)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


RT = ['rt.policy:=fifo', 'rt.priority:=70']


def _series(victim: str, kills: int, env: dict, work: Path, drv: Driver,
            rt: bool = True) -> dict:
    """Kill ``victim`` ('plant' | 'controller') ``kills`` times; reactions [ms]. ``rt``: the
    nodes with the real-time settings (RT; the plant on its loop thread)."""
    work.mkdir(parents=True, exist_ok=True)
    k = 0
    extra = RT if rt else []

    def plant(paused: bool) -> Proc:
        nonlocal k
        k += 1
        drv.prepare(f'sim_plant_{k}')
        return Proc('sim_plant', f'sim_plant_{k}', ['clock:=wall', f'paused:={str(paused)}',
                                                    *(['wall_loop:=thread'] if rt else []),
                                                    *extra],
                    work / f'plant_{k}.log', env)

    def controller(mode: str) -> Proc:
        nonlocal k
        k += 1
        drv.prepare(f'fstpid_controller_{k}')
        return Proc('fstpid_controller', f'fstpid_controller_{k}',
                    [f"mode:='{mode}'", 'state_decimation:=100', *extra],
                    work / f'ctl_{k}.log', env)

    if victim == 'plant':
        survivor = controller('pid')
        active = plant(False)
        new_spare = lambda: plant(True)  # noqa: E731
        release = {'paused': False}
        down, back, ready = 'no valid speed sample', 'speed samples back', 'sim_plant: clock='
    else:
        survivor = plant(False)
        active = controller('pid')
        new_spare = lambda: controller('off')  # noqa: E731
        release = {'mode': 'pid'}
        down, back = 'no valid voltage_command', 'voltage_command resumed'
        ready = 'fstpid_controller ready'
    # spares start while earlier kills run: process start-up under load takes seconds
    spares = [new_spare() for _ in range(min(SPARES, kills))]
    reactions, failures, stuck = [], [], None
    splits: list[str] = []      # plant killed: the controller's split of each reaction
    try:
        for i in range(kills):
            # the loop runs (commands flow) and the next spare is up before the kill
            n_cmd = drv.commands
            if not drv.spin_until(lambda n=n_cmd: drv.commands > n + 300, 60.0):
                # the loop's commands stopped reaching this process: the series ends here
                # with the kills measured so far (kept, not lost with an exception); the note
                # then says "after kill i" (the last one made)
                stuck = i - 1
                print(f'{victim} series: no commands seen for 60 s before kill {i + 1}; '
                      f'survivor: {survivor.text()[-300:]!r}; active: '
                      f'{active.text()[-300:]!r}', file=sys.stderr)
                break
            spare = spares.pop(0)
            assert drv.spin_until(lambda sp=spare: ready in sp.text(), 60.0), spare.text()[-500:]
            n_down = len(survivor.stamps(down))
            n_chk = len(CHECKED.findall(survivor.text()))
            t_kill = time.time()
            active.kill()
            if drv.spin_until(lambda n=n_down: len(survivor.stamps(down)) > n, WAIT_S):
                # the victim was alive when it stamped its last sample: a kill that this
                # process, starved of the CPU between reading the clock and kill(2), sent
                # later than t_kill is not counted as the survivor's reaction time
                ref = max(t_kill, drv.last_stamp) if victim == 'plant' else t_kill
                reactions.append((survivor.stamps(down)[n_down] - ref) * 1e3)
            else:
                failures.append(i)
                reactions.append(float('inf'))
            if victim == 'plant':
                # logged right after the 0 V: where the time went (its check after the
                # deadline, the last sample's way in)
                drv.spin_until(lambda n=n_chk: len(CHECKED.findall(survivor.text())) > n, 2.0)
                chk = CHECKED.findall(survivor.text())
                splits.append(chk[n_chk][1] if len(chk) > n_chk else '')
            n_back = len(survivor.stamps(back))
            if not (drv.set(spare.node, release) and drv.spin_until(
                    lambda n=n_back: len(survivor.stamps(back)) > n, 30.0)):
                stuck = i       # the loop did not come back within 30 s: end of the series
                spares.insert(0, spare)     # stopped below with the others
                break
            active.log.unlink()
            active = spare
            if len(spares) + i + 1 < kills:
                spares.append(new_spare())
    finally:
        for p in (*spares, active, survivor):
            p.stop()
    return {'reactions': np.asarray(reactions), 'failures': failures, 'stuck': stuck,
            'splits': splits}


def _figs(prefix: str, r: dict, what: str, where: str) -> dict:
    a = r['reactions']
    if a.size == 0:
        return {}
    # a kill without any reaction within the wait counts as the wait (a lower bound)
    a = np.where(np.isfinite(a), a, WAIT_S * 1e3)
    goal = (TIMEOUT_S + 0.02) * 1e3
    over = int(np.sum(a > goal))
    note = (f'{what}; {a.size} kills: {over} over {goal:.0f} ms, {int(np.sum(a > 1000.0))} '
            f'over 1 s, {len(r["failures"])} without a reaction within {WAIT_S:g} s (counted '
            f'as {WAIT_S:g} s); worst {", ".join(f"{v:.0f}" for v in np.sort(a)[-5:][::-1])} '
            f'ms; {where}')
    # the controller-killed series has no splits (the plant's watchdog has one stage)
    split = [f'{v:.0f} ms: {t}' for v, t in zip(a, r.get('splits') or [''] * a.size,
                                                 strict=True) if v > goal and t]
    if split:
        note += '; the controller said of those over the goal: ' + '; '.join(split[:5])
    if r.get('stuck') is not None:
        note += (f'; the loop did not come back within 30 s after kill {r["stuck"] + 1} (or '
                 'the next spare did not answer its parameter service within 20 s, or the '
                 "loop's commands stopped reaching the bench for 60 s): series ended there")
    out = {}
    for q, name in ((50, 'p50'), (99, 'p99'), (100, 'p100')):
        out[f'{prefix}_{name}'] = {'value': round(float(np.percentile(a, q)), 1), 'unit': 'ms',
                                   'note': note}
    out[f'{prefix}_over_goal'] = {'value': over, 'unit': 'kills',
                                  'note': f'reactions above timeout + 20 ms ({goal:.0f} ms)'}
    return out


def complete() -> bool:
    """Every series has kills (none of the PMSM_FAULT_*KILLS set to 0)."""
    return all(os.environ.get(v, '1') != '0' for v in
               ('PMSM_FAULT_KILLS', 'PMSM_FAULT_BASELINE_KILLS', 'PMSM_FAULT_SHM_KILLS'))


def run() -> dict:
    kills = int(os.environ.get('PMSM_FAULT_KILLS', '200'))
    base_kills = int(os.environ.get('PMSM_FAULT_BASELINE_KILLS', '60'))
    shm_kills = int(os.environ.get('PMSM_FAULT_SHM_KILLS', '30'))
    figs = {}
    with tempfile.TemporaryDirectory(prefix='pmsm_faults_') as tmp:
        tmp = Path(tmp)
        empty = tmp / 'empty_profile.xml'
        empty.write_text(EMPTY_PROFILE)
        env = dict(os.environ, PYTHONUNBUFFERED='1')
        env_shm = dict(env, FASTRTPS_DEFAULT_PROFILES_FILE=str(empty))
        load = Load(tmp / 'load')
        drv = Driver()
        t0 = time.monotonic()
        try:
            res = {
                'plant': _series('plant', kills, env, tmp / 'plant', drv),
                'controller': _series('controller', kills, env, tmp / 'ctl', drv),
                'plant_default': _series('plant', base_kills, env, tmp / 'plant_default',
                                         drv, rt=False),
                'controller_default': _series('controller', base_kills, env,
                                              tmp / 'ctl_default', drv, rt=False),
                'plant_shm': _series('plant', shm_kills, env_shm, tmp / 'plant_shm', drv,
                                     rt=False),
                'controller_shm': _series('controller', shm_kills, env_shm, tmp / 'ctl_shm',
                                          drv, rt=False),
            }
        finally:
            drv.close()
            load.stop()
        minutes = (time.monotonic() - t0) / 60.0
    la = os.getloadavg()
    where = (f'1 kHz wall clock, timeout 0.1 s, {load.runs} lockstep experiments (Test 1, '
             f'recorder on) alongside in {minutes:.0f} min ({load.failed} failed'
             f'{", exit " + ", ".join(map(str, load.codes)) if load.codes else ""}), 2-core '
             f'machine shared with other work (load average {la[0]:.1f})')
    profile = ('user traffic over UDP (pmsm_common/dds profile), every thread of both peers at '
               'SCHED_FIFO 70 (rt.threads process; the plant on its loop thread)')
    default = ('baseline: the default settings (SCHED_OTHER, the plant on its timer), user '
               'traffic over UDP')
    shm = ('baseline: the default settings and the shared-memory transport (rmw_fastrtps '
           'default)')
    figs.update(_figs('kill_reaction_ms_plant_killed', res['plant'],
                      f"plant killed, the controller's 0 V; {profile}", where))
    figs.update(_figs('kill_reaction_ms_controller_killed', res['controller'],
                      f"controller killed, the plant's 0 V; {profile}", where))
    figs.update(_figs('kill_reaction_ms_plant_killed_default', res['plant_default'],
                      f"plant killed, the controller's 0 V; {default}", where))
    figs.update(_figs('kill_reaction_ms_controller_killed_default', res['controller_default'],
                      f"controller killed, the plant's 0 V; {default}", where))
    figs.update(_figs('kill_reaction_ms_plant_killed_shm', res['plant_shm'],
                      f"plant killed, the controller's 0 V; {shm}", where))
    figs.update(_figs('kill_reaction_ms_controller_killed_shm', res['controller_shm'],
                      f"controller killed, the plant's 0 V; {shm}", where))
    both = np.concatenate([res['plant']['reactions'], res['controller']['reactions']])
    if both.size == 0:
        return figs
    both = np.where(np.isfinite(both), both, WAIT_S * 1e3)
    figs['kill_reaction_ms_p100'] = {
        'value': round(float(both.max()), 1), 'unit': 'ms',
        'note': f'worst of both cases ({both.size} kills; goal <= '
                f'{(TIMEOUT_S + 0.02) * 1e3:.0f} ms); {profile}; {where}'}
    for q, name in ((50, 'p50'), (99, 'p99')):
        figs[f'kill_reaction_ms_{name}'] = {
            'value': round(float(np.percentile(both, q)), 1), 'unit': 'ms',
            'note': f'both cases ({both.size} kills); {profile}; {where}'}
    return figs


if __name__ == '__main__':
    main(run)
