"""Benchmarks of a colcon install tree: is the first ``~/tune`` as fast as the second?

The workspace is built with colcon into a temporary folder (what a ROS user does), then
``fstpid_controller`` and ``acs_tuner`` are started from ``install/<pkg>/lib/<pkg>/`` with
``install/setup.sh`` sourced, and ``~/tune`` is called twice (default ACS settings, the Table 1
model). The kernels' cache (pmsm_common.jit) is keyed on the sources' hash, so the install tree
loads what the checkout compiled. Side by side: the same from the venv's console scripts, and
the install tree with an empty cache (what every first call cost before: it compiles).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchkit import ROOT, VENV_BIN, main, start, stop
from pmsm_common.drive import DRIVE

SRC = ROOT / 'src'
NUM, DEN = (list(map(float, c)) for c in DRIVE.model_rad())  # the nominal model, rad/s per V


def _build(tmp: Path) -> Path:
    env = dict(os.environ)
    env.pop('PYTHONPATH', None)
    r = subprocess.run(
        [str(VENV_BIN / 'colcon'), 'build', '--base-paths', str(SRC), '--build-base',
         str(tmp / 'build'), '--install-base', str(tmp / 'install'), '--event-handlers',
         'console_direct-'], cwd=tmp, env=env, capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        raise RuntimeError(f'colcon build failed: {(r.stdout + r.stderr)[-2000:]}')
    return tmp / 'install'


def _sourced_env(install: Path) -> dict[str, str]:
    base = dict(os.environ, AMENT_PREFIX_PATH=str(VENV_BIN.parent))
    base.pop('PYTHONPATH', None)
    out = subprocess.run(['bash', '-c', f'. "{install}/setup.sh" && env -0'], env=base,
                         capture_output=True, timeout=60, check=True).stdout
    return dict(kv.split('=', 1) for kv in out.decode().split('\0') if '=' in kv)


def _config(name: str, install: Path | None) -> Path:
    if install is not None:
        found = sorted(install.glob(f'*/share/*/config/{name}'))
        if found:
            return found[0]
    found = sorted(SRC.glob(f'*/config/{name}'))
    if not found:
        raise RuntimeError(f'no config/{name}')
    return found[0]


def _exe(pkg: str, name: str, install: Path | None) -> str:
    return str(install / pkg / 'lib' / pkg / name if install is not None else VENV_BIN / name)


def tune_twice(install: Path | None, env: dict[str, str], log: Path) -> dict:
    """Start the controller and the tuner (from ``install`` or the venv), call ``~/tune``
    twice; wall times of each call."""
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    ns = ['--ros-args', '-r', '__ns:=/bench']
    model = ['-p', f'model.num:={NUM}', '-p', f'model.den:={DEN}', '-p',
             'controller_timeout:=30.0']
    t_start = time.perf_counter()
    procs = [start([_exe(pkg, exe, install), *ns, '--params-file', str(_config(cfg, install)),
                    *extra], log.with_suffix(f'.{exe}.log'), env=env)
             for pkg, exe, cfg, extra in (
                 ('pmsm_controller', 'fstpid_controller', 'fstpid_controller.yaml', []),
                 ('pmsm_acs_tuner', 'acs_tuner', 'acs_tuner.yaml', model))]

    def logs() -> str:
        return ''.join(log.with_suffix(f'.{e}.log').read_text()
                       for e in ('fstpid_controller', 'acs_tuner'))

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    node = Node('bench_install_caller', namespace='/bench', context=ctx)
    ex.add_node(node)
    cli = node.create_client(Trigger, 'acs_tuner/tune')
    ctrl = node.create_client(GetParameters, 'fstpid_controller/get_parameters')
    calls = []
    try:
        deadline = time.monotonic() + 300.0
        while not (cli.service_is_ready() and ctrl.service_is_ready()):
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                raise RuntimeError(f'the nodes did not come up: {logs()[-2000:]}')
            ex.spin_once(timeout_sec=0.05)
        ready = time.perf_counter() - t_start
        for _ in range(2):
            t0 = time.perf_counter()
            fut = cli.call_async(Trigger.Request())
            while not fut.done() and time.perf_counter() - t0 < 900.0:
                ex.spin_once(timeout_sec=0.1)
            wall = time.perf_counter() - t0
            res = fut.result()
            if res is None or not res.success:
                raise RuntimeError(f'~/tune failed: {res.message if res else "no answer"}')
            calls.append((wall, json.loads(res.message)))
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for p in procs:
            stop(p, 15)
    return {'ready': ready, 'first': calls[0][0], 'second': calls[1][0],
            'tune_s': calls[0][1].get('seconds'), 'same': calls[0][1]['gains'] ==
            calls[1][1]['gains']}


def run() -> dict:
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix='bench_install_') as d:
        tmp = Path(d)
        t0 = time.perf_counter()
        install = _build(tmp)
        build_s = time.perf_counter() - t0
        env = _sourced_env(install)
        where = subprocess.run([sys.executable, '-c', 'import pmsm_acs_tuner.closed_loop as m;'
                                'print(m.__file__)'], env=env, capture_output=True, text=True,
                               timeout=60, check=True).stdout.strip()
        if not where.startswith(str(install)):
            raise RuntimeError(f'the tuner is not imported from the install tree: {where}')
        inst = tune_twice(install, env, tmp / 'install.log')
        venv = tune_twice(None, dict(os.environ), tmp / 'venv.log')
        cold = tune_twice(install, dict(env, PMSM_NUMBA_CACHE_DIR=str(tmp / 'empty_cache')),
                          tmp / 'cold.log')
    same = 'same gains both calls' if inst['same'] else 'DIFFERENT gains'
    return {
        'tune_first_call_s_install': {
            'value': inst['first'], 'unit': 's',
            'note': f'first ~/tune (default ACS 20 x 50, Table 1 model, pid) on acs_tuner and '
                    f'fstpid_controller started from a colcon install tree; goal <= 5 s; '
                    f'second call {inst["second"]:.2f} s ({same}); the tune itself '
                    f'{inst["tune_s"]:.2f} s; load avg {load:.1f}'},
        'tune_second_call_s_install': {
            'value': inst['second'], 'unit': 's', 'note': 'the same, second call'},
        'tune_first_call_s_venv': {
            'value': venv['first'], 'unit': 's',
            'note': f'the same from the venv console scripts (second {venv["second"]:.2f} s)'},
        'tune_first_call_s_install_empty_cache': {
            'value': cold['first'], 'unit': 's',
            'note': 'the install tree with an empty kernel cache (PMSM_NUMBA_CACHE_DIR): the '
                    'compile every first call paid when the cache was keyed on file paths'},
        'colcon_build_s': {'value': build_s, 'unit': 's',
                           'note': 'colcon build of the workspace into a fresh folder'},
    }


if __name__ == '__main__':
    main(run)
