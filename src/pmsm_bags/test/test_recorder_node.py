"""recorder as an in-process node: what it does before the first message comes in."""

from __future__ import annotations

from rclpy.parameter import Parameter


def test_parameter_snapshot_paid_for_at_start(ros, tmp_path, monkeypatch):
    # the controller's snapshot (typesupport and rosbags deserializer of ParameterEvent) is
    # built once at start, not in the callback when the controller appears mid-run
    from pmsm_bags import recorder_node

    seen: list[tuple[str, int]] = []
    trim = recorder_node.trim_cdr

    def spy(type_name: str, data: bytes) -> bytes:
        seen.append((type_name, len(data)))
        return trim(type_name, data)

    monkeypatch.setattr(recorder_node, 'trim_cdr', spy)
    node = ros.add(recorder_node.RecorderNode(
        context=ros.context, namespace='/pmsm',
        parameter_overrides=[Parameter('output', value=str(tmp_path / 'bag'))]))
    try:
        assert [t for t, _n in seen] == ['rcl_interfaces/msg/ParameterEvent']
        assert node.writer is not None and node.writer.written == 0
    finally:
        assert node.close()


def test_gil_switch_interval_set_for_the_process(ros, tmp_path):
    import sys

    from pmsm_bags.recorder_node import RecorderNode

    before = sys.getswitchinterval()
    try:
        node = ros.add(RecorderNode(
            context=ros.context, namespace='/pmsm',
            parameter_overrides=[Parameter('output', value=str(tmp_path / 'bag')),
                                 Parameter('gil_switch_interval', value=0.0007)]))
        assert sys.getswitchinterval() == 0.0007
        assert node.close()
    finally:
        sys.setswitchinterval(before)
