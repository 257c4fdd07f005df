"""DAQ backends without hardware: the fake device and the nidaqmx-missing path."""

from __future__ import annotations

import pytest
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
    assert ys[-1] == pytest.approx(2.0 * 2.144e4 / 22044.0, rel=1e-3)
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
