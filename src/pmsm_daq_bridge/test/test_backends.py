"""DAQ backends without hardware: the fake device and the nidaqmx-missing path."""

from __future__ import annotations

import pytest
from pmsm_common.drive import DRIVE
from pmsm_daq_bridge.backends import (
    BackendUnavailable,
    DaqError,
    FakeBackend,
    NidaqmxBackend,
    make_backend,
)


def _runtime_present() -> bool:
    try:
        import nidaqmx.system

        nidaqmx.system.System.local().driver_version  # noqa: B018 - probes the runtime
        return True
    except Exception:  # noqa: BLE001
        return False


def test_fake_backend_is_the_plant():
    b = FakeBackend(ts=1e-3)
    b.open()
    b.write_voltage(2.0)
    ys = [b.read_speed_volts() for _ in range(3000)]
    assert ys[0] == 0.0
    assert ys[-1] == pytest.approx(2.0 * DRIVE.model.static_gain, rel=1e-3)
    b.write_voltage(9.0)  # the USB-6008 AO clamps at 5 V
    assert b.u == 5.0
    b.close()
    assert b.writes[-1] == 0.0 and not b.is_open


def test_fake_backend_failure_window():
    b = FakeBackend(fail_after=3, fail_for=2)
    b.open()                          # op 0
    b.write_voltage(1.0)              # op 1
    b.read_speed_volts()              # op 2
    with pytest.raises(DaqError):
        b.read_speed_volts()          # op 3 fails
    with pytest.raises(DaqError):
        b.open()                      # op 4 fails (reconnect attempt)
    b.open()                          # op 5 works again
    b.read_speed_volts()


@pytest.mark.skipif(_runtime_present(), reason='NI-DAQmx runtime installed here')
def test_nidaqmx_backend_without_runtime_says_so():
    b = make_backend('nidaqmx', device='Dev1')
    with pytest.raises(BackendUnavailable, match='NI-DAQmx runtime is not installed'):
        b.open()
    b.close()  # nothing open: a no-op


def test_nidaqmx_backend_validates_arguments():
    with pytest.raises(ValueError, match='ai_terminal'):
        NidaqmxBackend(ai_terminal='bogus')
    with pytest.raises(ValueError, match='ai_min'):
        NidaqmxBackend(ai_min=5.0, ai_max=-5.0)
    with pytest.raises(ValueError, match='backend'):
        make_backend('usb')


class _FakeTask:
    """Stands in for nidaqmx.Task: records channel set-up, writes and reads."""

    instances: list = []

    def __init__(self):
        self.channels, self.written, self.closed, self.fail = [], [], False, False
        outer = self

        class _Chans:
            def add_ai_voltage_chan(self, name, terminal_config, min_val, max_val):
                outer.channels.append(('ai', name, terminal_config, min_val, max_val))

            def add_ao_voltage_chan(self, name, min_val, max_val):
                outer.channels.append(('ao', name, min_val, max_val))

        self.ai_channels = self.ao_channels = _Chans()
        _FakeTask.instances.append(self)

    def write(self, v):
        if self.fail:
            import nidaqmx.errors

            raise nidaqmx.errors.DaqError('device disconnected', -50405)
        self.written.append(v)

    def read(self):
        if self.fail:
            import nidaqmx.errors

            raise nidaqmx.errors.DaqError('device disconnected', -50405)
        return 1.25

    def close(self):
        self.closed = True


def test_nidaqmx_backend_against_a_stand_in_driver(monkeypatch):
    import nidaqmx
    import nidaqmx.system
    from nidaqmx.constants import TerminalConfiguration

    class _Dev:
        name = 'Dev1'

    class _Sys:
        devices = [_Dev()]

    monkeypatch.setattr(nidaqmx.system.System, 'local', staticmethod(lambda: _Sys()))
    monkeypatch.setattr(nidaqmx, 'Task', _FakeTask)
    _FakeTask.instances.clear()
    b = NidaqmxBackend(device='Dev1', ai_terminal='rse')
    b.open()
    ai, ao = _FakeTask.instances
    assert ai.channels == [('ai', 'Dev1/ai0', TerminalConfiguration.RSE, -10.0, 10.0)]
    assert ao.channels == [('ao', 'Dev1/ao0', 0.0, 5.0)] and ao.written == [0.0]
    b.write_voltage(2.5)
    assert ao.written[-1] == 2.5 and b.read_speed_volts() == 1.25
    ai.fail = True
    with pytest.raises(DaqError, match='read failed'):
        b.read_speed_volts()
    b.close()
    assert ao.written[-1] == 0.0 and ai.closed and ao.closed
    with pytest.raises(BackendUnavailable, match="'Dev7' not found"):
        NidaqmxBackend(device='Dev7').open()


class _ClockedTask(_FakeTask):
    """A stand-in AI task with a sample clock: records the timing, serves queued blocks."""

    def __init__(self):
        super().__init__()
        self.timing_cfg, self.started, self.blocks, self.read_args = None, False, [], []
        outer = self

        class _Timing:
            def cfg_samp_clk_timing(self, rate, sample_mode, samps_per_chan):
                outer.timing_cfg = (rate, sample_mode, samps_per_chan)

        class _Stream:
            @property
            def avail_samp_per_chan(self):
                return len(outer.blocks[0]) if outer.blocks else 0

        self.timing, self.in_stream = _Timing(), _Stream()

    def start(self):
        self.started = True

    def read(self, number_of_samples_per_channel=None, timeout=None):
        self.read_args.append((number_of_samples_per_channel, timeout))
        if number_of_samples_per_channel is None or self.fail:
            return super().read()
        if not self.blocks:
            return [0.5]                       # the one sample waited for
        return self.blocks.pop(0)


def test_nidaqmx_backend_clocked_ai_mean(monkeypatch):
    import nidaqmx
    import nidaqmx.system
    from nidaqmx.constants import READ_ALL_AVAILABLE, AcquisitionType

    class _Dev:
        name = 'Dev1'

    class _Sys:
        devices = [_Dev()]

    monkeypatch.setattr(nidaqmx.system.System, 'local', staticmethod(lambda: _Sys()))
    monkeypatch.setattr(nidaqmx, 'Task', _ClockedTask)
    _FakeTask.instances.clear()
    b = NidaqmxBackend(device='Dev1', rate_hz=100.0, ai_oversample=10)
    b.open()
    ai, ao = _FakeTask.instances
    # a continuous hardware-timed task at 10 samples per period, two seconds of buffer
    assert ai.timing_cfg == (1000.0, AcquisitionType.CONTINUOUS, 2000) and ai.started
    assert ao.timing_cfg is None and not ao.started        # the AO stays on demand
    # all available samples are read; the mean is over the last period's 10
    ai.blocks.append([9.0] * 5 + [float(i) for i in range(10)])
    assert b.read_speed_volts() == pytest.approx(4.5) and b.ai_samples == 10
    assert ai.read_args[-1] == (READ_ALL_AVAILABLE, 0.0)
    # a short block (the loop came early): the mean of what arrived
    ai.blocks.append([1.0, 2.0, 3.0])
    assert b.read_speed_volts() == pytest.approx(2.0) and b.ai_samples == 3
    # nothing new: wait (at most two periods) for one sample
    assert b.read_speed_volts() == 0.5 and b.ai_waits == 1
    assert ai.read_args[-1] == (1, pytest.approx(0.02))
    ai.fail = True
    ai.blocks.append([1.0])
    with pytest.raises(DaqError, match='read failed'):
        b.read_speed_volts()
    b.close()
    assert ao.written[-1] == 0.0 and ai.closed


def test_nidaqmx_backend_on_demand_with_one_sample(monkeypatch):
    import nidaqmx
    import nidaqmx.system

    class _Dev:
        name = 'Dev1'

    class _Sys:
        devices = [_Dev()]

    monkeypatch.setattr(nidaqmx.system.System, 'local', staticmethod(lambda: _Sys()))
    monkeypatch.setattr(nidaqmx, 'Task', _ClockedTask)
    _FakeTask.instances.clear()
    b = NidaqmxBackend(device='Dev1', rate_hz=100.0, ai_oversample=1)
    b.open()
    ai, _ = _FakeTask.instances
    assert ai.timing_cfg is None and not ai.started
    assert b.read_speed_volts() == 1.25 and b.ai_samples == 1
    assert ai.read_args == [(None, None)]
