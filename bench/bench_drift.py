"""Drift figures: the drive keeps its model true while it runs (doc/drift.md).

* Offline, end to end (:func:`pmsm_bringup.experiments.drift_run.drift_scenario`): the
  nominal physical drive identified as the identification node does it, then 20 s of the
  closed loop (PI ``drift_run.GAINS``, the reference stepping +-10 % every 0.5 s) with the
  load inertia x3 from 5 s on, watched; the time to the alarm (``drift_detect_s``), the
  re-identified model's static gain and dominant pole against the changed drive's own
  small-signal model, the retune (``pmsm tune``'s tuner at the drift watch's phase margin)
  verified on the changed drive, the margins of the gains in force on its small-signal model
  before and after, Test 1's settling before the change and after it with the new gains.
* ``drift_false_alarms_10min_offline``: 10 minutes of the steady drive, watched (simulated).
* ``drift_false_alarms_10min``: the same as real nodes on the wall clock (sim_plant with the
  physical model, fstpid_controller, drift_watch; a reference stepper in this process), for
  ``PMSM_BENCH_DRIFT_WALL_S`` seconds (default 600; 0: not run, the figure kept from before).

Run: ``make bench BENCH_ARGS=drift`` (inside scripts/isolated: the wall-clock run starts
nodes).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

from benchkit import fig, load_note, main, node_command, start, stop, wait_for_line

WALL_S = float(os.environ.get('PMSM_BENCH_DRIFT_WALL_S', '600'))
_COMPLETE = WALL_S >= 600


def complete() -> bool:
    return _COMPLETE


def scenario_figures() -> dict:
    from pmsm_acs_tuner.drift_watch_node import PARAMS
    from pmsm_bringup.experiments.drift_run import drift_scenario

    pm = PARAMS['retune.min_phase_margin_deg'].default
    t0 = time.perf_counter()
    out = drift_scenario({'j_load': 3e-3}, t_change=5.0, duration=20.0,
                         tuner_settings={'acs.seed': 0, 'cost.min_phase_margin_deg': pm})
    secs = time.perf_counter() - t0
    what = ('physical drive, load inertia x3 at 5 s of 20 s, the reference +-10 % every '
            f'0.5 s; watched model {out["model"]["name"]} (identified on the nominal drive)')
    figs = {'drift_detect_s': fig(out['detect_s'], 's', f'{what}; alarm after the change')}
    if out['detect_s'] is None:
        return figs
    mb, ma = out['margins_before'], out['margins_after']
    ver = out['retune']
    gains = ', '.join(f'{k} {v:.4g}' for k, v in ver['gains_in_force'].items())
    figs.update({
        'drift_reid_gain_error_percent': fig(
            100.0 * out['gain_error'], '%', 'static gain of the model refitted from 2 s of '
            "the loop after the alarm, against the changed drive's small-signal model"),
        'drift_reid_pole_error_percent': fig(
            100.0 * out['pole_error'], '%', '|dominant pole - its small-signal one| / |that '
            f'pole|; refitted {_pole(out["reid"]["dominant_pole"])} 1/s, the watched model\'s '
            f'{_pole(out["model_pole"])} 1/s'),
        'drift_retune_gain_margin_db': fig(
            ma['gain_margin_db'], 'dB', f"the retuned gains ({gains}; {ver['verdict']} on the "
            f"changed drive) on its small-signal model; the gains before: "
            f"{mb['gain_margin_db']:.3g} dB"),
        'drift_retune_phase_margin_deg': fig(
            ma['phase_margin_deg'], 'deg', f'the same; before: {mb["phase_margin_deg"]:.3g} deg '
            f'(retune at cost.min_phase_margin_deg {pm:g})'),
        'drift_retune_verified': fig(float(ver['verdict'] == 'verified'), '',
                                     f'1: verified on the changed drive ({ver["verdict"]})'),
        'drift_test1_settling_ms_after': fig(
            1e3 * out['test1_settling_after'] if out['test1_settling_after'] is not None
            else float('nan'), 'ms', 'Test 1 on the changed drive with the retuned gains'),
        'drift_test1_settling_ms_before': fig(
            1e3 * out['test1_settling_before'] if out['test1_settling_before'] is not None
            else float('nan'), 'ms', 'Test 1 on the nominal drive with the gains before; '
            f'the changed drive with them: {_ms(out["test1_settling_after_old_gains"])}'),
        'drift_scenario_s': fig(secs, 's', f'the whole offline scenario; {load_note()}'),
    })
    return figs


def _pole(p) -> str:
    return f'{p[0]:.4g}{p[1]:+.4g}j'


def _ms(v) -> str:
    return 'not settled' if v is None else f'{1e3 * v:.4g} ms'


def offline_false_alarms() -> dict:
    from pmsm_bringup.experiments.drift_run import false_alarms

    t0 = time.perf_counter()
    out = false_alarms(600.0)
    return {'drift_false_alarms_10min_offline': fig(
        out['alarms'], '', f"{out['seconds']:.0f} s of the steady physical drive simulated, "
        f"watched at a stated run length of {out['arl_s']:g} s (CUSUM threshold "
        f"{out['h']:.3g}); {time.perf_counter() - t0:.0f} s to compute")}


def wall_false_alarms(seconds: float) -> dict:
    """The nodes on the wall clock for ``seconds``: alarms counted from ~/events."""
    import rclpy
    from pmsm_bringup.experiments.drift_run import GAINS, R0, drive_model
    from pmsm_common.ros_runtime import use_dds_profile
    from pmsm_daq_bridge.physical import load_physical_drive
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Float64, String

    ns = '/drift_bench'
    m = drive_model(load_physical_drive())
    tmp = Path(tempfile.mkdtemp(prefix='pmsm_drift_bench_'))

    def lst(v):
        return '[' + ','.join(repr(float(x)) for x in v) + ']'

    plant = start(node_command('sim_plant', ns, '-p', 'model:=physical', '-p',
                               'noise_std:=0.005', '-p', 'command_timeout:=0.5'),
                  tmp / 'sim_plant.log')
    ctl = start(node_command('fstpid_controller', ns, '-p', 'mode:=pid',
                             *[a for k, v in GAINS.items() for a in ('-p', f'{k}:={v!r}')],
                             '-p', "plants:=['']"), tmp / 'ctl.log')
    watch = None
    use_dds_profile()
    rclpy.init()
    node = Node('drift_bench_stepper', namespace=ns)
    events: list[dict] = []
    node.create_subscription(String, 'drift_watch/events',
                             lambda msg: events.append(json.loads(msg.data)),
                             QoSProfile(depth=100))
    pub = node.create_publisher(Float64, 'speed_reference', QoSProfile(depth=10))
    flips = [0]

    def step():
        flips[0] += 1
        pub.publish(Float64(data=R0 * (1.1 if flips[0] % 2 else 0.9)))

    node.create_timer(0.5, step, clock=Clock(clock_type=ClockType.STEADY_TIME))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        # the drive at work first (at its operating point, the reference stepping), then the
        # watch started on it: a running drive watched
        pub.publish(Float64(data=R0))
        t_up = time.monotonic() + 5.0
        while time.monotonic() < t_up:
            ex.spin_once(timeout_sec=0.1)
        watch = start(node_command('drift_watch', ns, '-p', 'model_source:=parameters',
                                   '-p', f'model.num:={lst(m["num"])}',
                                   '-p', f'model.den:={lst(m["den"])}', '-p', "retune:='off'",
                                   '-p', 'command_topic:=sim_plant/applied_voltage'),
                      tmp / 'watch.log')
        wait_for_line(tmp / 'watch.log', 'drift_watch ready', watch, 60.0,
                      idle=lambda: ex.spin_once(timeout_sec=0.05))
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.1)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        for p in (watch, ctl, plant):
            if p is not None:
                stop(p)
    alarms = sum(e['event'] == 'drift_detected' for e in events)
    models = sum(e['event'] == 'model' for e in events)
    realigned = sum(e['event'] == 'realigned' for e in events)
    for e in events:
        if e['event'] == 'drift_detected':
            print(f'bench drift: an alarm on the steady drive: {e}', file=sys.stderr)
    log = (tmp / 'sim_plant.log').read_text(errors='replace')
    misses = log.splitlines()[-1][-160:] if log else ''
    return {'drift_false_alarms_10min': fig(
        alarms, '', f'{seconds:.0f} s on the wall clock: sim_plant (physical model, noise '
        '5 mV), fstpid_controller, drift_watch (on sim_plant/applied_voltage) as processes, '
        'the reference stepping +-10 % '
        f'every 0.5 s; {models} model event(s), {realigned} realignment(s) of the pairing; '
        f'the plant\'s last line: {misses!r}; '
        f'{load_note()}')}


def run() -> dict:
    figs = scenario_figures()
    figs.update(offline_false_alarms())
    if WALL_S > 0:
        figs.update(wall_false_alarms(WALL_S))
    return figs


if __name__ == '__main__':
    main(run)
