"""Helpers of the stress tests: parameter calls over the wire, a probe node, bounds bookkeeping.

Nothing here starts a process; the tests do (``procs``) or make nodes in-process (``ros``).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from pmsm_common.drive import DRIVE
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                 reliability=ReliabilityPolicy.RELIABLE)
U_MIN, U_MAX = DRIVE.u_range     # V, the DAC range every default config uses
MAX_SPEED = DRIVE.max_speed      # rad/s, +-10 V of speed signal at 10 pi rad/s per V


def pvalue(v) -> ParameterValue:
    """A ``rcl_interfaces/ParameterValue`` holding the Python value ``v`` (any ROS type)."""
    pv = ParameterValue()
    if isinstance(v, bool):
        pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, v
    elif isinstance(v, int):
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, v
    elif isinstance(v, float):
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, v
    elif isinstance(v, str):
        pv.type, pv.string_value = ParameterType.PARAMETER_STRING, v
    elif isinstance(v, list) and all(isinstance(x, bool) for x in v) and v:
        pv.type, pv.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, v
    elif isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v) \
            and v:
        pv.type, pv.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, v
    elif isinstance(v, list) and all(isinstance(x, float) for x in v):
        pv.type, pv.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, v
    elif isinstance(v, list) and all(isinstance(x, str) for x in v):
        pv.type, pv.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, v
    else:
        raise TypeError(f'no ROS parameter type for {v!r}')
    return pv


def value_of(pv: ParameterValue):
    t = pv.type
    return {ParameterType.PARAMETER_BOOL: lambda: pv.bool_value,
            ParameterType.PARAMETER_INTEGER: lambda: pv.integer_value,
            ParameterType.PARAMETER_DOUBLE: lambda: pv.double_value,
            ParameterType.PARAMETER_STRING: lambda: pv.string_value,
            ParameterType.PARAMETER_DOUBLE_ARRAY: lambda: list(pv.double_array_value),
            ParameterType.PARAMETER_INTEGER_ARRAY: lambda: list(pv.integer_array_value),
            ParameterType.PARAMETER_STRING_ARRAY: lambda: list(pv.string_array_value),
            ParameterType.PARAMETER_BOOL_ARRAY: lambda: list(pv.bool_array_value),
            }.get(t, lambda: None)()


class ParamClient:
    """The standard parameter services of one remote node, called from a helper node.

    ``spin_until(pred, timeout)`` is the caller's way to spin its executor (the ``ros``
    fixture's or a :class:`GraphProbe`'s).
    """

    def __init__(self, helper, target: str, spin_until) -> None:
        self.target = target
        self.spin_until = spin_until
        self.set_cli = helper.create_client(SetParameters, f'{target}/set_parameters')
        self.atomic_cli = helper.create_client(SetParametersAtomically,
                                               f'{target}/set_parameters_atomically')
        self.get_cli = helper.create_client(GetParameters, f'{target}/get_parameters')

    def _call(self, cli, req, timeout: float):
        from pmsm_common.ros_runtime import ResentCall

        assert self.spin_until(cli.service_is_ready, timeout), f'{cli.srv_name} not ready'
        call = ResentCall(cli, req)       # parameter services: a dropped answer is asked again
        if not self.spin_until(call.done, timeout):
            call.cancel()
            raise AssertionError(f'{cli.srv_name}: no answer')
        return call.result()

    def set(self, values: dict, timeout: float = 5.0) -> list:
        """One SetParameters call; the list of SetParametersResult (one per name)."""
        req = SetParameters.Request(parameters=[ParameterMsg(name=k, value=pvalue(v))
                                                for k, v in values.items()])
        return list(self._call(self.set_cli, req, timeout).results)

    def set_atomically(self, values: dict, timeout: float = 5.0):
        req = SetParametersAtomically.Request(
            parameters=[ParameterMsg(name=k, value=pvalue(v)) for k, v in values.items()])
        return self._call(self.atomic_cli, req, timeout).result

    def get(self, names: list[str], timeout: float = 5.0) -> dict:
        res = self._call(self.get_cli, GetParameters.Request(names=names), timeout)
        return {n: value_of(v) for n, v in zip(names, res.values, strict=True)}


def speed_msg(v: float, t: float) -> JointState:
    m = JointState()
    m.name = ['motor']
    m.velocity = [v]
    sec = math.floor(t) if math.isfinite(t) else 0
    m.header.stamp.sec = int(max(0, min(sec, 2**31 - 1)))
    m.header.stamp.nanosec = int(max(0, min((t - sec) * 1e9, 999_999_999))) \
        if math.isfinite(t) else 0
    return m


@dataclass
class Watch:
    """Everything a probe saw on the loop topics, with receive times [s, monotonic]; the
    ``*_src`` lists by publish time instead (the DDS source timestamp: the publisher's wall
    clock [s], free of the probe's delivery and scheduling delay)."""

    applied: list[tuple[float, float]] = field(default_factory=list)
    applied_src: list[tuple[float, float]] = field(default_factory=list)  # publish times
    commands: list[tuple[float, float]] = field(default_factory=list)
    commands_src: list[tuple[float, float]] = field(default_factory=list)  # publish times
    speeds: list[tuple[float, float, float]] = field(default_factory=list)  # (t_rx, stamp, v)
    states: list[tuple[float, dict]] = field(default_factory=list)
    states_src: list[tuple[float, dict]] = field(default_factory=list)      # publish times

    def applied_outside(self, lo: float = U_MIN, hi: float = U_MAX, start: int = 0
                        ) -> list[float]:
        """Applied voltages (from index ``start``) outside ``[lo, hi]`` (NaN counts)."""
        return [v for _, v in self.applied[start:] if not (lo <= v <= hi)]

    def commands_outside(self, lo: float = U_MIN, hi: float = U_MAX, start: int = 0
                         ) -> list[float]:
        """Commands seen (from index ``start``) outside ``[lo, hi]`` (NaN counts)."""
        return [v for _, v in self.commands[start:] if not (lo <= v <= hi)]


def attach_probe(node, ns: str = '/pmsm', plant: str = 'sim_plant',
                 controller: str = 'fstpid_controller', watch: Watch | None = None) -> Watch:
    """Subscribe ``node`` to the loop topics of namespace ``ns``; returns the :class:`Watch`."""
    w = watch or Watch()
    now = time.monotonic

    def on_state(m: Float64MultiArray, info) -> None:
        names = m.layout.dim[0].label.split(',') if m.layout.dim else []
        row = dict(zip(names, m.data, strict=False))
        w.states.append((now(), row))
        w.states_src.append((info['source_timestamp'] * 1e-9, row))

    def on_command(m: Float64, info) -> None:
        w.commands.append((now(), m.data))
        w.commands_src.append((info['source_timestamp'] * 1e-9, m.data))

    def on_applied(m: Float64, info) -> None:
        w.applied.append((now(), m.data))
        w.applied_src.append((info['source_timestamp'] * 1e-9, m.data))

    # (callbacks with the message info: not with rclpy's EventsExecutor, which fails on them)
    node.create_subscription(Float64, f'{ns}/{plant}/applied_voltage', on_applied, QOS)
    node.create_subscription(Float64, f'{ns}/voltage_command', on_command, QOS)
    node.create_subscription(
        JointState, f'{ns}/speed',
        lambda m: w.speeds.append((now(), m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                                   m.velocity[0] if len(m.velocity) else math.nan)), QOS)
    node.create_subscription(Float64MultiArray, f'{ns}/{controller}/state', on_state, QOS)
    return w


def pmsm_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run the ``pmsm`` command of the venv."""
    return subprocess.run([str(VENV_BIN / 'pmsm'), *args], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ))


class GraphProbe:
    """A probe node in its own context and executor, for graph tests with real processes."""

    def __init__(self, name: str = 'stress_probe', ns: str = '/pmsm') -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self.ns = ns
        self.watch = attach_probe(self.node, ns)
        self.pub_ref = self.node.create_publisher(Float64, f'{ns}/speed_reference', QOS)
        self.pub_load = self.node.create_publisher(Float64, f'{ns}/load_torque', QOS)

    def spin_until(self, pred, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return bool(pred())

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.01)

    def status(self, node: str, pred=lambda values: True, timeout: float = 10.0):
        """The first ``~/status`` of ``node`` (a dict of its key/values, and 'message' and
        'level') for which ``pred`` holds, within ``timeout`` s; None if none."""
        from diagnostic_msgs.msg import DiagnosticStatus
        from pmsm_daq_bridge.ros_status import STATUS_QOS

        got: list[dict] = []

        def on(m) -> None:
            d = {kv.key: kv.value for kv in m.values}
            d.update(message=m.message, level=int.from_bytes(m.level, 'little')
                     if isinstance(m.level, bytes) else int(m.level))
            got.append(d)

        sub = self.node.create_subscription(DiagnosticStatus, f'{self.ns}/{node}/status', on,
                                            STATUS_QOS)
        try:
            self.spin_until(lambda: any(pred(d) for d in got), timeout)
        finally:
            self.node.destroy_subscription(sub)
        return next((d for d in got if pred(d)), None)

    def params(self, node: str) -> ParamClient:
        return ParamClient(self.node, f'{self.ns}/{node}', self.spin_until)

    def trigger(self, service: str, timeout: float = 10.0):
        from std_srvs.srv import Trigger

        cli = self.node.create_client(Trigger, f'{self.ns}/{service}')
        if not self.spin_until(cli.service_is_ready, timeout):
            return None
        fut = cli.call_async(Trigger.Request())
        self.spin_until(fut.done, timeout)
        return fut.result() if fut.done() else None

    def close(self) -> None:
        try:
            self.ex.remove_node(self.node)
            self.node.destroy_node()
        finally:
            self.ex.shutdown(timeout_sec=1.0)
            self.rclpy.try_shutdown(context=self.context)
