"""The phases of a run on the graph shared by ``pmsm demo``, ``pmsm make-bags`` and
``pmsm experiment``.

* :func:`identify_recorded`: the identification node's ``~/identify`` recorded from rest into a
  bag;
* :func:`tune`: the tuner node's ``~/tune`` with given settings, with its convergence history;
* :func:`tune_loop`, :func:`identified_load_gain`: the loop to tune on (Test 1's step under
  the normal load, referred to the input through the identified model's load gain on the LTI
  plant; on a drive in speed mode the drive takes the load up: none in the model);
* :func:`load_gains_file`: gains from a tuner summary (``pmsm tune --json``, a run's tune);
  :func:`default_gains`: the last tune's gains, else the controller config's;
* :func:`new_run_dir`, :class:`Progress`: a new run folder, progress lines;
* :data:`TUNER`, :data:`DEMO`, :data:`SHORT`: the settings of each phase.

rclpy only through the graph's client (:class:`~pmsm_bringup.graph.ros_client.GraphClient`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from pmsm_common.drive import DRIVE, plant_load_gain

from pmsm_controller import controllers

from ..graph import GraphError, GraphSession, load_graph_config
from .paper_tests import NORMAL_LOAD, make_experiment
from .runner import EXPERIMENT_TOPICS, LOOP_TOPICS, start_recorder, stop_recorder

__all__ = ['DEMO', 'SHORT', 'TUNER', 'Progress', 'default_gains', 'identified_load_gain',
           'identify_recorded', 'json_answer', 'load_gains_file', 'new_run_dir', 'tune',
           'tune_loop']

# Tuner parameters of each tune (set on the tuner node before the call): the PID gains
# alone, then the FSTOPID gains with its normalizing gains Ke, Kde.
TUNER = {
    'pid': {'target': 'pid'},
    'fstpid': {'target': 'fstpid'},
}
# The demo's identification horizons [s of simulated time]: a 3 s chirp (0.2..60 Hz) and
# 0.5 s per validation signal fit the 2-minute budget (the node answers a lockstep sample in
# several ms); the node's defaults (8 s, 2 s) are for a long run.
DEMO = {
    'identification': {'chirp.duration': 3.0, 'validation.duration': 0.5, 'settle_time': 0.2},
}
# --short: the same path on small horizons (seconds of simulated time, a small colony: 80
# candidates, enough for the search to find passing gains on Table 1 with every seed tried,
# PID and FSTOPID; with fewer a tune can end with no candidate passed, and is refused).
SHORT = {
    'identification': {'chirp.duration': 1.0, 'validation.duration': 0.25,
                       'validation.signals': ['step'], 'settle_time': 0.1,
                       'structures': ['p1', 'p2']},
    'acs_tuner': {'acs.ants': 10, 'acs.iterations': 8},
    'duration': 1.0,
    't_step': 0.5,
}


def new_run_dir(root: Path) -> Path:
    """A new folder ``root/<UTC time>`` (``-2``, ``-3``... if taken); never an existing one."""
    root.mkdir(parents=True, exist_ok=True)
    stem = time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())
    for i in range(1, 1000):
        d = root / (stem if i == 1 else f'{stem}-{i}')
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise GraphError(f'cannot make a new run folder under {root}')


class Progress:
    """Progress lines on stderr: ``[  12.3 s] phase: text``."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()

    def __call__(self, text: str) -> None:
        print(f'[{time.monotonic() - self.t0:6.1f} s] {text}', file=sys.stderr, flush=True)


def json_answer(ok: bool, msg: str, what: str) -> dict:
    """The JSON object of a Trigger answer ``(ok, msg)``; a GraphError naming ``what`` if the
    call failed or the message is not a JSON object."""
    if not ok:
        try:                      # a JSON answer (the tuner's): its reason, not the whole
            why = json.loads(msg).get('reason') or msg
        except (ValueError, AttributeError):
            why = msg
        raise GraphError(f'{what} failed: {why}')
    try:
        data = json.loads(msg)
    except ValueError:
        raise GraphError(f'{what}: the answer is not JSON: {msg[:200]!r}') from None
    if not isinstance(data, dict):
        raise GraphError(f'{what}: the answer is not a JSON object')
    return data


def identified_load_gain(idres: dict, spv: float, plant: str = 'lti') -> float:
    """Load gain [V per N m] of the identified model with the drive profile's motor on the
    load path of ``plant`` (``pmsm_common.drive.plant_load_gain``: the derivation of
    ``load_gain``, as the LTI sim_plant derives its own; 0 on a drive in speed mode)."""
    try:
        return float(plant_load_gain(plant, idres['num'], idres['den'], spv, DRIVE.motor))
    except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
        raise GraphError(f'identified model unusable for the load gain: {exc}') from None


def tune_loop(idres: dict, spv: float, plant: str = 'lti') -> dict:
    """Tuner settings for the loop the tests run: Test 1's step under the normal load torque,
    referred to the input through the load gain of the identified model ``idres`` on the LTI
    plant; on ``plant`` ``'physical'`` or ``'daq_bridge'`` (a drive in speed mode, whose own
    speed loop takes the load up) the load gain is 0."""
    return {'loop.reference': float(make_experiment(1, spv).reference),
            'loop.load_time': 0.0, 'loop.load_torque': float(NORMAL_LOAD),
            'loop.volts_per_newton_metre': identified_load_gain(idres, spv, plant)}


def _record(sess: GraphSession, bag: Path, extra: tuple[str, ...] = ()):
    """Start a recorder on ``bag`` (the experiment topics and ``extra``); returns its spec."""
    return start_recorder(sess, bag, list(LOOP_TOPICS[:2]),
                          record=[*EXPERIMENT_TOPICS, *extra])


def tune(c, tuner: str, progress, params: dict, what: str, sess: GraphSession | None = None,
         bag: Path | None = None) -> dict:
    """Set ``params`` on the tuner node, call its ``~/tune`` and return the answer, with the
    convergence history (``progress``: a :class:`~pmsm_bringup.graph.ros_client.ProgressLog`
    of the tuner's ``~/progress``) and the parameters set. With ``sess`` and ``bag`` the call
    is recorded (the verification on the plant, its steps and the gains' parameter events).

    Parameters
    ----------
    c : GraphClient
    tuner : str
        The tuner node.
    params : dict
        Tuner parameters (``target``, ``loop.*``...).
    what : str
        Names the call in errors.
    """
    if sess is not None and bag is not None:
        rec = _record(sess, bag)
        try:
            return tune(c, tuner, progress, params, what)
        finally:
            stop_recorder(sess, rec)
    c.set_parameters(tuner, params)
    progress.take()
    res = json_answer(*c.trigger(f'{tuner}/tune', timeout=300.0), what)
    c.spin(0.1)  # the last progress messages
    res['history'] = progress.take()
    res['tuner_parameters'] = params
    return res


def identify_recorded(sess: GraphSession, bag: Path, timeout: float = 300.0, say=None) -> dict:
    """Call ``identification/identify`` with the run recorded into ``bag``; returns its JSON.

    The record starts at rest: the plant is paused and reset and the controller set off (so
    nothing answers the samples until the identification node does) before the recorder and
    the plant start; afterwards the plant is paused again and the controller's mode restored.
    """
    c = sess.client
    ctrl = sess.node('controller')
    plant = sess.node('plant')
    ident = sess.node('identification')
    mode = c.get_parameters(ctrl, ['mode'])['mode']
    c.set_parameters(plant, {'paused': True, 'pause_at': -1.0})
    ok, msg = c.trigger(f'{plant}/reset')
    if not ok:
        raise GraphError(f'{plant}/reset failed: {msg}')
    c.set_parameters(ctrl, {'mode': 'off'})
    rec = _record(sess, bag, (f'{ident}/result',))
    if say:
        say(f'identify: recording to {bag}')
    try:
        c.set_parameters(plant, {'paused': False})
        ok, msg = c.trigger(f'{ident}/identify', timeout=timeout)
    finally:
        try:
            c.set_parameters(plant, {'paused': True})
        finally:
            stop_recorder(sess, rec)
    c.set_parameters(ctrl, {'mode': mode})
    return json_answer(ok, msg, 'identification')


def default_gains(config: Path | None = None) -> tuple[dict, str]:
    """The gains of an experiment given none: those of the last tune
    (:func:`pmsm_acs_tuner.last_tune.read_last_tune`), else the controller's configured ones
    (its parameter file in the graph config). Returns ``(gains, where they come from)``.

    Raises
    ------
    ValueError
        Neither a last tune nor gains in the controller's parameter file.
    """
    import yaml
    from pmsm_acs_tuner.last_tune import last_tune_path, read_last_tune

    rec = read_last_tune()
    if rec is not None:
        g = rec['gains']
        gains = {k: float(g[k]) for k in controllers.TUNABLE if k in g}
        if all(math.isfinite(v) and v >= 0 for v in gains.values()):
            return gains, (f'the gains of the last tune ({rec.get("source", "?")}, '
                           f'{rec.get("time", "?")}; {last_tune_path()})')
    cfg = load_graph_config(config)
    name, entry = next(((n, e) for n, e in cfg.nodes.items()
                        if e.get('role') == 'controller'), (None, {}))
    path = cfg.source.parent / entry.get('config', f'{name}.yaml')
    try:
        doc = yaml.safe_load(path.read_text())
        params = next(v['ros__parameters'] for k, v in doc.items()
                      if str(k).split('/')[-1] in (name, '*', '**'))
        gains = {k: float(params[k]) for k in ('kp', 'ki', 'kd')}
    except (OSError, ValueError, TypeError, KeyError, StopIteration, AttributeError,
            yaml.YAMLError):
        raise ValueError(f'no gains: no last tune in {last_tune_path()} and no kp, ki, kd in '
                         f'{path}; give --gains KP,KI,KD or --gains-file JSON') from None
    return gains, f'no last tune in {last_tune_path()}: the controller config\'s gains ({path})'


def load_gains_file(path: Path) -> dict:
    """Gains from a tuner summary (``{"gains": {"kp", "ki", "kd", ["ke", "kde",
    "setpoint_weight", ...]}}``: Kp, Ki, Kd and whatever else of
    :data:`pmsm_controller.controllers.TUNABLE` it has)."""
    try:
        data = json.loads(Path(path).read_text())
        g = data['gains']
        out = {k: float(g[k]) for k in ('kp', 'ki', 'kd')}
        out.update({k: float(g[k]) for k in controllers.TUNABLE if k in g})
    except OSError as exc:
        raise ValueError(f'cannot read gains file {path}: {exc.strerror}') from None
    except (ValueError, KeyError, TypeError):
        raise ValueError(f'gains file {path}: expected JSON with "gains": {{"kp", "ki", '
                         f'"kd"}}') from None
    if not all(math.isfinite(v) and v >= 0 for v in out.values()):
        raise ValueError(f'gains file {path}: gains must be finite and >= 0')
    return out
