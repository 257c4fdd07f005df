"""One of the paper's tests, run and recorded on a started graph (rclpy only through the
graph's client, imported when a run starts).

:func:`run_one` runs an :class:`~pmsm_bringup.experiments.paper_tests.Experiment` on a
:class:`~pmsm_bringup.graph.GraphSession`: the plant is paused, a recorder process is started
on ``<out>/<name>/bag`` and awaited until it has subscribed to every loop topic, and the test
runs by the lockstep protocol of :class:`pmsm_bringup.graph.ros_client.ExperimentDriver`. The
recorder is then stopped (SIGINT: the bag is finalized), the trace is read back from the bag
and the metrics are measured after the last reference step
(:func:`pmsm_bringup.experiments.paper_tests.experiment_metrics`). ``<out>/<name>/`` gets
``bag/``, ``trace.npz`` and ``result.json``.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
from pmsm_bags.bag import BagError

from pmsm_controller import controllers

from ..graph import GraphError, GraphSession, node_specs
from .paper_tests import METRIC_KEYS, Experiment, Trace, experiment_metrics, read_trace

__all__ = ['EXPERIMENT_TOPICS', 'LOOP_TOPICS', 'run_one', 'start_recorder', 'stop_recorder']

LOOP_TOPICS = ('speed', 'voltage_command', 'speed_reference', 'load_torque',
               'fstpid_controller/state')


# What an experiment's bag holds: the loop, the controller's state and its parameters (all
# that replay-check and the report need). /clock and ~/applied_voltage (two more 1 kHz
# streams) are left out: on a loaded machine a recorder that falls more than the writers'
# 10-sample history behind loses messages.
EXPERIMENT_TOPICS = ['speed', 'voltage_command', 'speed_reference', 'load_torque',
                     'fstpid_controller/state', '/parameter_events']


def _recorder_spec(sess: GraphSession, bag: Path, topics: list[str] | None = None):
    rec = sess.cfg.recorder_name
    over = {}
    if topics is not None:
        over[rec] = {'topics': [sess.client.full(t) for t in topics],
                     'record_all_pmsm': False}
    specs = node_specs(sess.cfg, sess.log_dir, record=bag, overrides=over)
    return next(s for s in specs if s.name == rec)


def start_recorder(sess: GraphSession, bag: Path, topics: list[str], timeout: float = 30.0,
                   record: list[str] | None = None, snapshot: bool = False):
    """Start a recorder process on ``bag``; wait until it is matched on every topic.

    The recorder logs ``N publisher(s) on TOPIC`` when its own participant sees the topic's
    publishers (from the subscription's matched event with ``executor: single``, from its own
    graph view with ``executor: events``, the default): that line (in this instance's output)
    is the event waited for, since a subscription shown on the pmsm process's graph may not be
    matched to the publisher yet on a loaded machine, and the graph may still list the
    previous recorder's subscriptions. With ``snapshot`` it also
    waits until the recorder has written the controller's parameter set into the bag. Then the
    loop topics this process publishes (``speed_reference``, ``load_torque``) wait until its
    writers have matched the recorder's readers.
    """
    c = sess.client
    spec = _recorder_spec(sess, bag, record)
    before = {t: c.subscription_gids(t, spec.name) for t in c.published
              if record is None or t in record}
    sess.sup.start(spec)
    waits = [(re.compile(rf'\b[1-9]\d* publisher\(s\) on {re.escape(c.full(t))}\b'),
              f'the recorder to match the publisher of {c.full(t)}') for t in topics]
    if snapshot:
        waits.append((re.compile(r'recorded the \d+ parameters of '),
                      "the recorder's snapshot of the controller's parameters"))
    for rx, what in waits:
        c.spin_until(lambda rx=rx: bool(rx.search(sess.sup.output(spec.name))), timeout, what)
    # and this process's own writers (reference, load) matched with the recorder's readers:
    # the recorder seeing them says nothing about this side's match
    for t, gids in before.items():
        c.wait_subscribers(t, 1, timeout, new=(spec.name, gids))
    return spec


def stop_recorder(sess: GraphSession, spec, drain: float = 0.0) -> int | None:
    """SIGINT the recorder and reap it; it takes what is still in flight until nothing came
    for its ``drain_quiet`` (at most ``drain_max``), then finalizes the bag. ``drain`` [s]
    spins this process first. Returns its exit code. (The next recorder is awaited on its own
    matched events, so the graph's stale entries of this one do not matter.)"""
    try:
        if sess.client is not None and drain > 0:
            sess.client.spin(drain)
    finally:  # even when the drain is cut short by a node dying: finalize the bag
        code = sess.sup.stop([spec.name]).get(spec.name)
    return code


class _Incomplete(Exception):  # noqa: N818 - internal signal
    """The recorded bag misses samples or commands."""


def _record_run(sess, drv, exp: Experiment, controller: dict, bag: Path, ctrl: str,
                name: str, say) -> Trace:
    """One recorded run; returns the trace read back from its bag."""
    period = 1.0 / float(sess.client.get_parameters(drv.plant, ['rate_hz'])['rate_hz'])
    drv.prepare(controller)
    topics = [t.replace('fstpid_controller', ctrl) for t in LOOP_TOPICS]
    spec = start_recorder(sess, bag, topics,
                          record=[t.replace('fstpid_controller', ctrl)
                                  for t in EXPERIMENT_TOPICS], snapshot=True)
    rec_ok = False
    try:
        say(f'{name}: recording to {bag}')
        drv.drive([tuple(s) for s in exp.segments], exp.duration, say)
        rec_ok = True
    finally:
        code = stop_recorder(sess, spec)
        if not rec_ok:
            say(f'{name}: run failed; partial bag finalized in {bag}')
    if code not in (0, None):
        raise GraphError(f'the recorder exited with code {code}; see '
                         f'{sess.log_dir / (spec.name + ".log")}')
    try:
        trace = read_trace(bag, sess.cfg.namespace, ctrl)
    except BagError as exc:
        raise GraphError(f'{name}: {exc}') from None
    # Sample n is taken at n Ts of plant time (the plant counts samples, and stops counting
    # while paused); in lockstep that is the stamp, on the wall clock the stamps also hold the
    # pauses, so the time axis is the sample index.
    trace.t = np.arange(trace.t.size) * period
    expected = int(round(exp.duration / period))
    n, nc = trace.t.size, trace.n_commands
    lockstep = sess.clock == 'lockstep'
    # (wall clock: sim_plant skips the sample at a pause_at instant, one per mid-run pause)
    ok = (n == expected and nc == n) if lockstep else \
        (expected - (len(exp.segments) - 1) <= n <= expected and nc >= n - 2)
    if not ok:
        raise _Incomplete(f'the bag holds {n} speed samples of {expected} and {nc} commands')
    return trace


def run_one(sess: GraphSession, exp: Experiment, controller: dict, out: Path, name: str,
            say=None, timeout: float = 120.0, retries: int = 2) -> dict:
    """Run one experiment on a started :class:`~pmsm_bringup.graph.GraphSession`.

    Parameters
    ----------
    sess : GraphSession
    exp : Experiment
    controller : dict
        Controller parameters (mode, kp, ki, kd, optionally ke, kde).
    out : Path
        Run folder; ``out/<name>/`` gets bag/, trace.npz, result.json.
    name : str
    say : callable, optional
        Progress messages.
    retries : int
        Reruns when the recording comes back incomplete (the earlier bag is kept as
        ``bag_incomplete_<n>``).

    Returns
    -------
    dict
        The result (also written to ``result.json``).

    Raises
    ------
    GraphError, NodeDied
        The run failed; the recorder has been stopped (bag finalized) before raising.
    """
    from ..graph.ros_client import ExperimentDriver

    say = say or (lambda s: None)
    folder = out / name
    bag = folder / 'bag'
    if bag.exists():
        raise GraphError(f'{bag} exists already: give a new --out folder')
    folder.mkdir(parents=True, exist_ok=True)
    client = sess.client
    plant = sess.node('plant')
    ctrl = sess.node('controller')
    drv = ExperimentDriver(client, plant=plant, controller=ctrl, timeout=timeout)
    t0 = time.monotonic()
    for t in ('speed_reference', 'load_torque'):
        client.publisher(t)
    attempts = []
    for attempt in range(retries + 1):
        if attempt:
            # lockstep is deterministic: the rerun is the same experiment; keep the evidence
            bag.rename(folder / f'bag_incomplete_{attempt}')
            say(f'{name}: {attempts[-1]}; running it again')
        try:
            trace = _record_run(sess, drv, exp, controller, bag, ctrl, name, say)
            break
        except _Incomplete as exc:
            attempts.append(str(exc))
    else:
        raise GraphError(f'{name}: {attempts[-1]} (after {retries + 1} attempts; the recorder '
                         'falls behind the loop: is the machine overloaded?)')
    trace.to_npz(folder / 'trace.npz')
    metrics = experiment_metrics(exp, trace.t, trace.speed)
    result = {
        'name': name,
        'test': exp.test,
        'controller': controller.get('mode'),
        'gains': {k: controller[k] for k in controllers.GAINS if k in controller},
        'metrics': {k: metrics[k] for k in METRIC_KEYS},
        'samples': int(trace.t.size),
        'u_range': ([float(np.nanmin(trace.u)), float(np.nanmax(trace.u))]
                    if np.isfinite(trace.u).any() else None),
        'clock': sess.clock,
        'experiment': exp.to_dict(),
        'bag': str(bag),
        'incomplete_attempts': attempts,
        'wall_seconds': round(time.monotonic() - t0, 3),
    }
    (folder / 'result.json').write_text(json.dumps(result, indent=2) + '\n')
    return result
