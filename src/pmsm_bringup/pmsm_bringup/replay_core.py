"""Offline use of recorded runs: extract the loop signals, replay-check, step metrics.

A recorded run (a bag of the graph) gives, in recorder receive order (log time):

* speed samples ``y[k]`` (``/pmsm/speed``, JointState ``velocity[0]``) with sample times
  ``t[k]`` (``header.stamp``; sim time from 0 in lockstep runs) [rad/s, s];
* references ``r`` (``/pmsm/speed_reference``) [rad/s], in force from their log time on;
* commands ``u_rec[j]`` (``/pmsm/voltage_command``) [V];
* controller parameters (``/parameter_events`` of the controller node: ``new_parameters``
  and ``changed_parameters``, applied in log-time order).

Pairing: the controller answers each sample with exactly one command, so command ``j`` is the
answer to the latest sample received before it, and the reference of sample ``k`` is the
latest reference received before it.

Replay-check feeds ``(t[k], r[k], y[k])`` and the parameters in force through the controller
law, carrying the law state across parameter changes, and compares ``u[k]`` with the recorded
``u_rec``: lockstep runs must match exactly (``u == u_rec`` as float64); wall-clock runs
within ``|u - u_rec| <= atol`` (default 1e-6 V), since there the order of a reference and a
sample can differ between the controller and the recorder.

No rclpy: messages are decoded with rosbags' type store (:func:`bag_mcap.decode`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pmsm_bringup.bag_mcap import BagError, BagMessage, BagReader, decode

SPEED = '/pmsm/speed'
REFERENCE = '/pmsm/speed_reference'
COMMAND = '/pmsm/voltage_command'
PARAMS = '/parameter_events'
CLOCK = '/clock'
CONTROLLER = '/pmsm/fstpid_controller'
EXPECTED = {
    SPEED: 'sensor_msgs/msg/JointState',
    REFERENCE: 'std_msgs/msg/Float64',
    COMMAND: 'std_msgs/msg/Float64',
    PARAMS: 'rcl_interfaces/msg/ParameterEvent',
}
# rcl_interfaces/msg/ParameterType
_PTYPE_FIELD = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                8: 'double_array_value', 9: 'string_array_value'}


@dataclass
class RecordedRun:
    """The loop signals of a bag (see the module docstring for the pairing rules)."""

    t: np.ndarray              # speed sample times [s] (header.stamp)
    speed: np.ndarray          # [rad/s]
    speed_log: np.ndarray      # receive times [ns]
    ref_log: np.ndarray        # [ns]
    ref: np.ndarray            # [rad/s]
    cmd_log: np.ndarray        # [ns]
    cmd: np.ndarray            # [V]
    params: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    clock_messages: int = 0

    @property
    def lockstep(self) -> bool:
        """A lockstep run: /clock recorded, or sample times that start at sim time ~0."""
        return bool(self.clock_messages > 0 or (self.t.size > 0 and self.t[0] < 1e5))

    def reference_at_samples(self) -> np.ndarray:
        """The reference in force at each speed sample (0 before the first one)."""
        idx = np.searchsorted(self.ref_log, self.speed_log, side='right') - 1
        ref = np.where(idx >= 0, self.ref[np.clip(idx, 0, None)] if self.ref.size else 0.0, 0.0)
        return np.asarray(ref, dtype=float)

    def command_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """``(k, j)``: sample index answered by each command (commands before any sample and
        second answers to one sample are left out)."""
        k = np.searchsorted(self.speed_log, self.cmd_log, side='right') - 1
        keep = k >= 0
        j = np.nonzero(keep)[0]
        k = k[keep]
        first = np.ones(k.size, dtype=bool)
        first[1:] = k[1:] != k[:-1]
        return k[first], j[first]

    def params_at(self, log_ns: int) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for t, p in self.params:
            if t > log_ns:
                break
            out.update(p)
        return out


def _param_value(pv: Any) -> Any:
    name = _PTYPE_FIELD.get(int(pv.type))
    if name is None:
        return None
    v = getattr(pv, name)
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def _check_types(reader: BagReader, required: list[str]) -> None:
    for topic in required:
        if topic not in reader.topics or reader.topics[topic].count == 0:
            raise BagError(f'{reader.directory}: no messages on {topic}')
    for topic, want in EXPECTED.items():
        got = reader.topics.get(topic)
        if got is not None and got.type != want:
            raise BagError(f'{reader.directory}: {topic} has type {got.type}, expected {want}')


def load_run(path: str, controller: str = CONTROLLER,
             required: tuple[str, ...] = (SPEED, COMMAND)) -> RecordedRun:
    """Read the loop signals of a bag; every problem raises :class:`BagError` (one line)."""
    with BagReader(path) as reader:
        _check_types(reader, list(required))
        t, y, ylog, rlog, r, clog, c = [], [], [], [], [], [], []
        params: list[tuple[int, dict[str, Any]]] = []
        clock = 0
        topics = [SPEED, REFERENCE, COMMAND, PARAMS, CLOCK]
        for m in reader.messages([x for x in topics if x in reader.topics]):
            if m.topic == SPEED:
                js = decode(EXPECTED[SPEED], m.data)
                if len(js.velocity) < 1:
                    raise BagError(f'{reader.directory}: a {SPEED} message without velocity')
                t.append(js.header.stamp.sec + 1e-9 * js.header.stamp.nanosec)
                y.append(float(js.velocity[0]))
                ylog.append(m.log_ns)
            elif m.topic == REFERENCE:
                rlog.append(m.log_ns)
                r.append(float(decode(EXPECTED[REFERENCE], m.data).data))
            elif m.topic == COMMAND:
                clog.append(m.log_ns)
                c.append(float(decode(EXPECTED[COMMAND], m.data).data))
            elif m.topic == PARAMS:
                ev = decode(EXPECTED[PARAMS], m.data)
                if ev.node != controller:
                    continue
                upd = {p.name: _param_value(p.value)
                       for p in list(ev.new_parameters) + list(ev.changed_parameters)}
                params.append((m.log_ns, upd))
            else:
                clock += 1
    return RecordedRun(np.array(t), np.array(y), np.array(ylog, dtype=np.int64),
                       np.array(rlog, dtype=np.int64), np.array(r),
                       np.array(clog, dtype=np.int64), np.array(c), params, clock)


def load_messages(path: str, topics: list[str] | None = None
                  ) -> tuple[dict[str, str], list[BagMessage]]:
    """``(topic -> type, raw messages in log-time order)`` of a bag, for online replay.

    Raises
    ------
    BagError
        A bad bag, or a selected topic that is not in it.
    """
    with BagReader(path) as reader:
        present = {n: t.type for n, t in reader.topics.items()}
        if topics:
            missing = [t for t in topics if t not in present]
            if missing:
                raise BagError(f'{reader.directory}: no topic {missing[0]} in the bag')
            present = {t: present[t] for t in topics}
        msgs = list(reader.messages(list(present)))
    return present, msgs


# --------------------------------------------------------------------------- replay-check

# A law runner: (params, t [s], r [rad/s], y [rad/s], state) -> (u [V], state).
LawRunner = Callable[[dict[str, Any], np.ndarray, np.ndarray, np.ndarray, Any],
                     tuple[np.ndarray, Any]]


@dataclass
class CheckResult:
    """Outcome of :func:`replay_check`."""

    ok: bool
    exact: bool
    compared: int
    mismatches: int
    max_abs_diff: float
    first: list[tuple[int, float, float, float]]  # (sample, t [s], recorded u, replayed u)
    atol: float

    def summary(self) -> str:
        kind = 'exact' if self.exact else f'|du| <= {self.atol:g} V'
        head = (f'{"match" if self.ok else "MISMATCH"} ({kind}): {self.compared} commands '
                f'compared, {self.mismatches} differ, max |du| = {self.max_abs_diff:.3g} V')
        lines = [head]
        for k, t, ur, u in self.first:
            lines.append(f'  sample {k} t={t:.6f} s: recorded {ur!r} V, replayed {u!r} V')
        return '\n'.join(lines)


def replay_check(run: RecordedRun, law: LawRunner, exact: bool | None = None,
                 atol: float = 1e-6, show: int = 5) -> CheckResult:
    """Run the recorded samples through ``law`` and compare with the recorded commands.

    Parameters
    ----------
    run : RecordedRun
    law : LawRunner
        Runs the controller law over a segment of samples with fixed parameters.
    exact : bool, optional
        Require float equality; default: ``run.lockstep``.
    atol : float >= 0 [V]
        Tolerance for non-exact comparison.
    show : int
        Number of first differences kept for the summary.

    Raises
    ------
    BagError
        No controller parameters in the bag.
    """
    if not run.params:
        raise BagError('the bag holds no parameters of the controller '
                       '(no /parameter_events from it)')
    exact = run.lockstep if exact is None else exact
    ref = run.reference_at_samples()
    n = run.t.size
    # parameter segments over the samples
    change_at = sorted({int(np.searchsorted(run.speed_log, t0, side='left'))
                        for t0, _ in run.params} | {0})
    change_at = [c for c in change_at if c < n] + [n]
    u = np.empty(n)
    state = None
    for a, b in zip(change_at[:-1], change_at[1:], strict=True):
        if b <= a:
            continue
        p = run.params_at(int(run.speed_log[a]))
        seg, state = law(p, run.t[a:b], ref[a:b], run.speed[a:b], state)
        u[a:b] = seg
    k, j = run.command_pairs()
    rec = run.cmd[j]
    rep = u[k]
    if exact:
        bad = ~((rec == rep) | (np.isnan(rec) & np.isnan(rep)))
    else:
        bad = ~(np.abs(rec - rep) <= atol)
    diff = np.abs(rec - rep)
    idx = np.nonzero(bad)[0][:show]
    first = [(int(k[i]), float(run.t[k[i]]), float(rec[i]), float(rep[i])) for i in idx]
    return CheckResult(not bad.any() and k.size > 0, exact, int(k.size), int(bad.sum()),
                       float(np.nanmax(diff)) if diff.size else 0.0, first, atol)


# --------------------------------------------------------------------------- metrics


def run_metrics(run: RecordedRun, band: float = 0.02) -> list[dict[str, Any]]:
    """Step metrics of each reference step of a run (``pmsm_acs_tuner.metrics``).

    A step starts at the first sample with a new reference and ends before the next step;
    ``y0`` is the reference before it (0 at the start). Ts is the median sample interval.
    """
    from pmsm_acs_tuner.metrics import step_metrics

    if run.t.size < 2:
        raise BagError('too few speed samples for step metrics')
    ts = float(np.median(np.diff(run.t)))
    if not ts > 0:
        raise BagError('speed sample times do not increase')
    ref = run.reference_at_samples()
    starts = [0] + list(np.nonzero(np.diff(ref) != 0)[0] + 1)
    out = []
    prev = 0.0
    for i, a in enumerate(starts):
        b = starts[i + 1] if i + 1 < len(starts) else ref.size
        r = float(ref[a])
        if r == prev or b - a < 2:
            prev = r
            continue
        m = step_metrics(run.speed[a:b], r, ts, y0=prev, band=band).row(0)
        out.append({'t_step': float(run.t[a]), 'reference': r, 'from': prev,
                    'samples': int(b - a), 'ts': ts, **m})
        prev = r
    return out
