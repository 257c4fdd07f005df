"""Offline use of recorded runs: extract the loop signals, replay-check, step metrics.

A recorded run (a bag of the graph) gives, ordered by publish time (the publisher's source
timestamp recorded by the recorder; equal to the receive time when it had none):

* speed samples ``y[k]`` (``/pmsm/speed``, JointState ``velocity[0]``) with sample times
  ``t[k]`` (``header.stamp``; sim time from 0 in lockstep runs) [rad/s, s];
* references ``r`` (``/pmsm/speed_reference``) [rad/s], in force from their time on;
* commands ``u_rec[j]`` (``/pmsm/voltage_command``) [V];
* controller parameters (``/parameter_events`` of the controller node: ``new_parameters``
  and ``changed_parameters``, applied in time order).

Pairing: the controller answers each sample with exactly one command, so command ``j`` is the
answer to the latest sample published before it, and the reference of sample ``k`` is the
latest reference published before it.

References are placed by the controller's own account when the bag has its ``~/state``
(``/pmsm/fstpid_controller/state``): the node publishes a state row the moment a new reference
arrives, whose ``t`` is the stamp of the last sample it had handled, so the reference is in
force from the next sample on (:func:`anchor_references`); every row of a newer node also
carries that stamp as ``reference_t``, so the first row showing the reference places it even
when the one published with it is not in the bag. Publish times of different
publishers cannot order a reference against the samples on their own: the recorder's
EventsExecutor gives receive times only, and a sample repaired by the reliable transport can
reach the recorder after a reference published later.

Replay-check (:func:`controller_simulator`) replays the controller node's sample handling on
these events and compares its output ``u[k]`` with the recorded ``u_rec``: lockstep runs must
match exactly (``u == u_rec`` as float64); wall-clock runs within ``|u - u_rec| <= atol``
(default 1e-6 V), since there a reference published within a sample period can reach the
controller before or after that sample.

No rclpy: messages are decoded with rosbags' type store (:func:`pmsm_bags.bag.decode`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pmsm_bags.bag import BagError, BagMessage, BagReader, decode

SPEED = '/pmsm/speed'
REFERENCE = '/pmsm/speed_reference'
COMMAND = '/pmsm/voltage_command'
PARAMS = '/parameter_events'
CLOCK = '/clock'
CONTROLLER = '/pmsm/fstpid_controller'
STATE_TYPE = 'std_msgs/msg/Float64MultiArray'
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
    speed_log: np.ndarray      # publish times [ns] (receive times if not recorded)
    ref_log: np.ndarray        # [ns]
    ref: np.ndarray            # [rad/s]
    cmd_log: np.ndarray        # [ns]
    cmd: np.ndarray            # [V]
    params: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    clock_messages: int = 0
    pair_offset: int | None = None   # set by replay_check (None: pair by time)

    @property
    def lockstep(self) -> bool:
        """A lockstep run: /clock recorded, or sample times that start at sim time ~0."""
        return bool(self.clock_messages > 0 or (self.t.size > 0 and self.t[0] < 1e5))

    def reference_at_samples(self) -> np.ndarray:
        """The reference in force at each speed sample (0 before the first one)."""
        idx = np.searchsorted(self.ref_log, self.speed_log, side='right') - 1
        ref = np.where(idx >= 0, self.ref[np.clip(idx, 0, None)] if self.ref.size else 0.0, 0.0)
        return np.asarray(ref, dtype=float)

    def watchdog_commands(self, gap_ns: int = 50_000_000) -> np.ndarray:
        """Mask of commands that are the controller's stale watchdog: exactly 0 V, at least
        ``gap_ns`` after the latest sample (the node's ``stale_timeout`` is 0.1 s)."""
        k = np.searchsorted(self.speed_log, self.cmd_log, side='right') - 1
        last = np.where(k >= 0, self.speed_log[np.clip(k, 0, None)], np.iinfo(np.int64).min)
        return (self.cmd == 0.0) & (k >= 0) & (self.cmd_log - last >= gap_ns)

    def count_offsets(self) -> list[int]:
        """Offsets ``o`` for which answer ``i + o`` can answer sample ``i`` one to one.

        Every sample is answered by exactly one command (the controller's, or another node's
        while the controller is off). The answers are the commands without the watchdog ones;
        at each end of a recording one sample or one answer can be missing (the recorder
        matched a publisher a little late, or stopped before the last answer), and a sample and
        its answer can reach the recorder in swapped order, so the alignment is known up to
        ``o`` in {-1, 0, 1}.
        """
        n = self.speed_log.size
        a = int((~self.watchdog_commands()).sum())
        return [o for o in (0, 1, -1) if n and abs((a - o) - n) <= 1 and a - o > 0]

    def command_pairs(self, offset: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(k, j)``: sample index answered by each command.

        With ``offset`` (default :attr:`pair_offset`) not None: answer ``i + offset`` pairs with
        sample ``i`` (see :meth:`count_offsets`). Otherwise (messages missing) command ``j`` is
        paired with the latest sample received before it.
        """
        offset = self.pair_offset if offset is None else offset
        n = self.speed_log.size
        if n == 0:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        wd = self.watchdog_commands()
        if offset is not None:
            answers = np.nonzero(~wd)[0]
            k = np.arange(n)
            i = k + offset
            ok = (i >= 0) & (i < answers.size)
            return k[ok], answers[i[ok]]
        k = np.searchsorted(self.speed_log, self.cmd_log, side='right') - 1
        keep = (k >= 0) & ~wd
        j = np.nonzero(keep)[0]
        k = k[keep]
        first = np.ones(k.size, dtype=bool)
        first[1:] = k[1:] != k[:-1]
        return k[first], j[first]

    @property
    def paired_by_count(self) -> bool:
        return self.pair_offset is not None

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


def _param_update(event: Any) -> dict[str, Any]:
    """``{name: value}`` of the new and changed parameters of a ParameterEvent."""
    return {p.name: _param_value(p.value)
            for p in list(event.new_parameters) + list(event.changed_parameters)}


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
        changes: list[tuple[float, float, int]] = []  # (new reference, t, time) of ~/state rows
        clock = 0
        state_topic = f'{controller}/state'
        st = reader.topics.get(state_topic)
        topics = [SPEED, REFERENCE, COMMAND, PARAMS, CLOCK]
        if st is not None and st.type == STATE_TYPE:
            topics.append(state_topic)
        shown = 0.0
        for m in reader.messages([x for x in topics if x in reader.topics]):
            if m.topic == SPEED:
                js = decode(EXPECTED[SPEED], m.data)
                if len(js.velocity) < 1:
                    raise BagError(f'{reader.directory}: a {SPEED} message without velocity')
                t.append(js.header.stamp.sec + 1e-9 * js.header.stamp.nanosec)
                y.append(float(js.velocity[0]))
                ylog.append(m.publish_ns)
            elif m.topic == REFERENCE:
                rlog.append(m.publish_ns)
                r.append(float(decode(EXPECTED[REFERENCE], m.data).data))
            elif m.topic == COMMAND:
                clog.append(m.publish_ns)
                c.append(float(decode(EXPECTED[COMMAND], m.data).data))
            elif m.topic == PARAMS:
                ev = decode(EXPECTED[PARAMS], m.data)
                if ev.node != controller:
                    continue
                params.append((m.publish_ns, _param_update(ev)))
            elif m.topic == state_topic:
                row = decode(STATE_TYPE, m.data)
                names = row.layout.dim[0].label.split(',') if len(row.layout.dim) else []
                # reference_t (newer rows): where the reference in force began, in every
                # row; t: the last sample when the row went out (right for the row
                # published with a new reference, not for a periodic row after it)
                at = 'reference_t' if 'reference_t' in names else 't'
                if 'reference' in names and at in names and len(row.data) >= len(names):
                    ref_now = float(row.data[names.index('reference')])
                    if ref_now != shown:
                        changes.append((ref_now, float(row.data[names.index(at)]),
                                        m.publish_ns))
                        shown = ref_now
            else:
                clock += 1
    # order of events = publish time (the publisher's source timestamp when the recorder
    # had it): receive order across topics is not the order on the wire
    ylog, yo = _sorted(ylog)
    rlog, ro = _sorted(rlog)
    clog, co = _sorted(clog)
    params.sort(key=lambda tp: tp[0])
    t_s, r_s = np.array(t)[yo], np.array(r)[ro]
    if changes:
        rlog, ro2 = _sorted(anchor_references(rlog, r_s, t_s, ylog, changes).tolist())
        r_s = r_s[ro2]
    return RecordedRun(t_s, np.array(y)[yo], ylog, rlog, r_s, clog, np.array(c)[co], params,
                       clock)


def anchor_references(ref_log: np.ndarray, ref: np.ndarray, t: np.ndarray,
                      speed_log: np.ndarray, changes: list[tuple[float, float, int]]
                      ) -> np.ndarray:
    """The references' times placed by the controller's account of when each one arrived.

    Parameters
    ----------
    ref_log, ref : (m,) arrays
        The references' recorded times [ns] (time order) and values [rad/s].
    t, speed_log : (n,) arrays
        The samples' stamps [s] and recorded times [ns].
    changes : list of (value, t_last, time)
        From the controller's ``~/state`` rows, in their order: each new reference it showed,
        the stamp of the last sample it had handled when that reference arrived (NaN: none
        yet) and the row's recorded time [ns]. A row recorded before the bag's first sample
        shows a reference that arrived before that sample, whatever its ``t_last`` (a sample
        of an earlier run: lockstep stamps restart at 0).

    Returns
    -------
    (m,) int64 array
        Each reference's time: the next sample's recorded time (a reference sorts before a
        sample of the same time) for a reference the controller showed, else as recorded.
    """
    out = np.array(ref_log, dtype=np.int64, copy=True)
    if not changes or t.size == 0:
        return out
    current = 0.0
    j = 0
    for i, v in enumerate(np.asarray(ref, dtype=float)):
        if not np.isfinite(v) or v == current:
            continue            # ignored by the controller, or no change it could show
        current = float(v)
        q = next((q for q in range(j, len(changes)) if changes[q][0] == current), None)
        if q is None:
            # no row in the bag shows it (lost, or superseded before a row went out): this
            # one as recorded, the later ones still by their rows (a break here left every
            # later step where a lagging recorder's receive order put it)
            continue
        _, last, row_ns = changes[q]
        j = q + 1
        if not np.isfinite(last) or row_ns < speed_log[0]:
            k = 0               # before the first sample
        else:
            hit = np.nonzero(t == last)[0]
            if hit.size == 0:
                continue
            k = int(hit[0]) + 1
        out[i] = speed_log[k] if k < speed_log.size else speed_log[-1] + 1
    return out


def _sorted(times: list[int]) -> tuple[np.ndarray, np.ndarray]:
    a = np.array(times, dtype=np.int64)
    order = np.argsort(a, kind='stable')
    return a[order], order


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

# A simulator: run -> (u (n,) [V] per speed sample, published (n,) bool: the controller
# answered that sample).
Simulator = Callable[[RecordedRun], tuple[np.ndarray, np.ndarray]]
# A law runner over a segment with fixed parameters (tests, simple laws):
# (params, t [s], r [rad/s], y [rad/s], state) -> (u [V], state).
LawRunner = Callable[[dict[str, Any], np.ndarray, np.ndarray, np.ndarray, Any],
                     tuple[np.ndarray, Any]]


def segment_simulator(law: LawRunner) -> Simulator:
    """A :data:`Simulator` from a segment law: parameters change where they were recorded,
    the law state carries across, every sample is answered."""

    def simulate(run: RecordedRun) -> tuple[np.ndarray, np.ndarray]:
        ref = run.reference_at_samples()
        n = run.t.size
        change_at = sorted({int(np.searchsorted(run.speed_log, t0, side='left'))
                            for t0, _ in run.params} | {0})
        change_at = [c for c in change_at if c < n] + [n]
        u = np.empty(n)
        state = None
        for a, b in zip(change_at[:-1], change_at[1:], strict=True):
            if b <= a:
                continue
            p = run.params_at(int(run.speed_log[a]))
            u[a:b], state = law(p, run.t[a:b], ref[a:b], run.speed[a:b], state)
        return u, np.ones(n, dtype=bool)

    return simulate


def controller_simulator(run: RecordedRun) -> tuple[np.ndarray, np.ndarray]:
    """The fstpid_controller node's sample handling, replayed on the recorded events.

    The node and this replay run the same code: a
    :class:`pmsm_controller.speed_controller.SpeedController`, here fed the recorded events in
    time order: parameter updates (applied as a whole, as the node applies each set),
    references, speed samples, watchdog commands; the answer to each sample comes from
    :meth:`RecordedRun.command_pairs`. When samples and answers are not one to one (wall
    clock: the controller itself can miss a sample on a loaded machine), a sample without an
    answer is taken as not received by the controller and skipped. While ``mode == off`` the
    answer to a sample is another node's command, tracked as the node does
    (``on_foreign_command``); a 0 V command 50 ms or more after the latest sample is the
    watchdog's (``on_timeout``: stale), after which the next sample returns bumplessly.
    Settings added to the node after a run was recorded take their defaults (the earlier
    behaviour: :data:`pmsm_controller.speed_controller.ADDED_SETTINGS`).
    """
    from pmsm_controller.rules import RulesError
    from pmsm_controller.speed_controller import SpeedController, missing_settings

    k_of, j_of = run.command_pairs()
    answer = dict(zip(k_of.tolist(), j_of.tolist(), strict=True))   # sample -> its answer
    by_count = run.paired_by_count
    watchdog = run.watchdog_commands()
    events: list[tuple[int, int, int]] = []     # (time ns, kind order, index)
    events += [(int(t), 0, i) for i, (t, _) in enumerate(run.params)]
    events += [(int(t), 1, i) for i, t in enumerate(run.ref_log)]
    events += [(int(t), 2, i) for i in np.nonzero(watchdog)[0] for t in [run.cmd_log[i]]]
    events += [(int(t), 3, i) for i, t in enumerate(run.speed_log)]
    events.sort()
    n = run.t.size
    u_out = np.full(n, np.nan)
    published = np.zeros(n, dtype=bool)
    values: dict[str, Any] = {}
    ctl: SpeedController | None = None
    reference = 0.0
    for _t, kind, i in events:
        if kind == 0:
            values.update(run.params[i][1])
            if missing_settings(values):
                continue
            try:
                if ctl is None:
                    ctl = SpeedController(values)
                    ctl.reference = reference
                else:
                    ctl.configure(values)
            except (ValueError, RulesError) as exc:
                raise BagError(f'recorded controller parameters are not usable: {exc}') \
                    from None
        elif kind == 1:
            if ctl is not None:
                ctl.on_reference(float(run.ref[i]))
            elif np.isfinite(run.ref[i]):
                reference = float(run.ref[i])
        elif kind == 2:
            # the controller's watchdog: no valid sample for stale_timeout -> 0 V, stale
            if ctl is not None and ctl.active and not ctl.stale:
                ctl.on_timeout()
        else:
            if ctl is None:
                continue
            active = ctl.active
            if not by_count and active and i not in answer:
                continue    # not answered: the controller did not receive this sample
            u = ctl.on_sample(float(run.t[i]), float(run.speed[i]))
            u_out[i] = u if u is not None else ctl.output
            published[i] = active
            if not active and i in answer:
                # another node answered this sample: the node tracks it (bumpless start)
                ctl.on_foreign_command(float(run.cmd[answer[i]]))
    if ctl is None:
        have = sorted(values)
        missing = missing_settings(values)
        raise BagError(f'the recorded controller parameters lack {", ".join(missing)}'
                       + (f' (have {", ".join(have)})' if have else ''))
    return u_out, published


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
    by_count: bool = True     # answers paired with samples one to one (nothing missing)
    offset: int = 0           # answer i + offset answers sample i

    def summary(self) -> str:
        kind = 'exact' if self.exact else f'|du| <= {self.atol:g} V'
        head = (f'{"match" if self.ok else "MISMATCH"} ({kind}): {self.compared} commands '
                f'compared, {self.mismatches} differ, max |du| = {self.max_abs_diff:.3g} V')
        lines = [head]
        if self.offset:
            what = ('the first answer is to a sample missing from the bag' if self.offset > 0
                    else 'the answer to the first sample is missing from the bag')
            lines.append(f'  note: {what} (alignment {self.offset:+d})')
        if not self.by_count:
            lines.append('  note: samples and answers are not one to one (messages missing from '
                         'the bag?): paired by time')
        for k, t, ur, u in self.first:
            lines.append(f'  sample {k} t={t:.6f} s: recorded {ur!r} V, replayed {u!r} V')
        return '\n'.join(lines)


def replay_check(run: RecordedRun, simulate: Simulator | None = None,
                 exact: bool | None = None, atol: float = 1e-6, show: int = 5) -> CheckResult:
    """Run the recorded samples through the law and compare with the recorded commands.

    Parameters
    ----------
    run : RecordedRun
    simulate : Simulator, optional
        Default :func:`controller_simulator` (the real controller law).
    exact : bool, optional
        Require float equality; default: ``run.lockstep``.
    atol : float >= 0 [V]
        Tolerance for non-exact comparison.
    show : int
        Number of first differences kept for the summary.

    Raises
    ------
    BagError
        No (or incomplete) controller parameters in the bag.
    """
    if not run.params:
        raise BagError('the bag holds no parameters of the controller '
                       '(no /parameter_events from it)')
    exact = run.lockstep if exact is None else exact
    best = None
    for offset in run.count_offsets() or [None]:
        run.pair_offset = offset
        u, published = (simulate or controller_simulator)(run)
        k, j = run.command_pairs()
        keep = published[k]
        k, j = k[keep], j[keep]
        rec, rep = run.cmd[j], u[k]
        nbad = int((~((rec == rep) | (np.isnan(rec) & np.isnan(rep)))).sum()) if exact else \
            int((~(np.abs(rec - rep) <= atol)).sum())
        if best is None or nbad < best[0]:
            best = (nbad, offset, k, rec, rep)
    _, run.pair_offset, k, rec, rep = best
    if exact:
        bad = ~((rec == rep) | (np.isnan(rec) & np.isnan(rep)))
    else:
        bad = ~(np.abs(rec - rep) <= atol)
    diff = np.abs(rec - rep)
    idx = np.nonzero(bad)[0][:show]
    first = [(int(k[i]), float(run.t[k[i]]), float(rec[i]), float(rep[i])) for i in idx]
    return CheckResult(not bad.any() and k.size > 0, exact, int(k.size), int(bad.sum()),
                       float(np.nanmax(diff)) if diff.size else 0.0, first, atol,
                       run.paired_by_count, run.pair_offset or 0)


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


# --------------------------------------------------------------------------- parameters


def recorded_parameters(path: str, node: str = CONTROLLER) -> dict[str, Any]:
    """The parameters of ``node`` at the end of a recorded run: its ``/parameter_events`` (the
    recorder's snapshot of the full set, then every change) applied in time order.

    This is what the run ran with (gains, mode, ``rate_hz``, ``d_filter_tau``, limits...), for
    a report or an analysis that must not assume it.

    Raises
    ------
    BagError
        A bad bag, or no parameter events of ``node`` in it.
    """
    with BagReader(path) as reader:
        _check_types(reader, [PARAMS])
        events = []
        for m in reader.messages([PARAMS]):
            ev = decode(EXPECTED[PARAMS], m.data)
            if ev.node == node:
                events.append((m.publish_ns, _param_update(ev)))
        if not events:
            raise BagError(f'{reader.directory}: no parameters of {node} in the bag')
    out: dict[str, Any] = {}
    for _t, upd in sorted(events, key=lambda tp: tp[0]):
        out.update(upd)
    return out
