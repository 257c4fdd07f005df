"""DAQ backends of the ``daq_bridge`` node: the NI USB-6008 through ``nidaqmx``, and a fake.

A backend does four things::

    open()                       connect; raises BackendUnavailable or DaqError
    write_voltage(u)             analog output [V] (the drive's speed setpoint input), on demand
    read_speed_volts() -> v      analog input [V] (the drive's analog speed output)
    close()                      0 V out (best effort), release the device

and tells how many AI samples its last reading averaged (``ai_samples``). The analog output
is software-timed (the USB-6008 has no AO clock). The analog input is read one of two ways
(``ai_oversample`` = N): N <= 1, one on-demand sample per read; N > 1, a continuous
hardware-timed AI task at ``N * rate_hz`` whose samples since the previous read are averaged
(the last N of them: ``pmsm_daq_bridge.ai_average``, less noise and aliasing than one sample,
``(N - 1) / (2 N)`` of a period of delay).

``DaqError`` is a device error during a run (the node goes to 0 V, reports it and reconnects);
``BackendUnavailable`` means the backend cannot work here at all (no NI-DAQmx runtime, no such
device): the node says so in one line and exits non-zero.
"""

from __future__ import annotations

import math
import time
from typing import Protocol

import numpy as np
from pmsm_common.drive import DRIVE

from pmsm_daq_bridge.ai_average import ai_clock_rate, period_mean
from pmsm_daq_bridge.daq_profile import CONVERTERS
from pmsm_daq_bridge.plant import Plant

__all__ = ['DaqError', 'BackendUnavailable', 'DaqBackend', 'FakeBackend', 'NidaqmxBackend',
           'TERMINAL_CONFIGS', 'make_backend']

TERMINAL_CONFIGS = ('differential', 'rse', 'nrse', 'pseudodifferential')


class DaqError(RuntimeError):
    """A device error during a run (read or write failed, device unplugged)."""


class BackendUnavailable(RuntimeError):
    """The backend cannot run on this machine (runtime or device missing)."""


class DaqBackend(Protocol):
    """Interface of a DAQ backend (see the module docstring)."""

    ai_samples: int     # AI samples averaged by the last read_speed_volts()

    def open(self) -> None: ...

    def write_voltage(self, u: float) -> None: ...

    def read_speed_volts(self) -> float: ...

    def close(self) -> None: ...


class FakeBackend:
    """A simulated drive behind the backend interface, with injectable device errors, noise and
    a slow read.

    With one sample per read (``ai_oversample <= 1``) each ``read_speed_volts`` returns the
    model output at the current sample and advances the model one period ``ts`` under the last
    written voltage. With ``N > 1`` it emulates the clocked AI task: the model runs at ``ts /
    N``, and a read advances it over the period since the previous read (under the voltage
    written before that read) and returns the mean of its ``N`` samples, the last one at the
    read. The drive profile's converters apply, without ADC quantization; ``noise_std`` is
    white noise on every AI sample and ``ripple_amplitude``, ``ripple_hz`` a sinusoid added to
    the speed signal (sampled at the AI sample times ``j ts / N``, as the real one would be:
    the inverter's or the tachometer's ripple, mains hum).

    Parameters
    ----------
    ts : float > 0 [s]
        Period of the bridge loop.
    fail_after : int
        Operations (open, write, read, counted from 0) before errors start; -1 never.
    fail_for : int >= 0
        Number of consecutive operations that fail from ``fail_after`` on (reconnect attempts
        included), after which the fake device works again.
    ai_oversample : int >= 0
        AI samples averaged per read (0 or 1: one on-demand sample).
    noise_std : float >= 0 [V]
        Noise on each AI sample.
    read_delay : float >= 0 [s]
        Each read takes at least this long (a slow device, deliberately).
    ripple_amplitude : float >= 0 [V]
        Amplitude of a sinusoid on the speed signal.
    ripple_hz : float >= 0 [Hz]
        Its frequency.
    seed : int
        Seed of the noise.
    """

    def __init__(self, ts: float = 0.01, fail_after: int = -1, fail_for: int = 3,
                 num=DRIVE.model.num, den=DRIVE.model.den, *, ai_oversample: int = 1,
                 noise_std: float = 0.0, read_delay: float = 0.0, ripple_amplitude: float = 0.0,
                 ripple_hz: float = 0.0, seed: int = 0) -> None:
        for name, v in (('noise_std', noise_std), ('read_delay', read_delay),
                        ('ripple_amplitude', ripple_amplitude), ('ripple_hz', ripple_hz)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f'{name} must be >= 0, got {v!r}')
        self.ai_oversample = max(int(ai_oversample), 1)
        self.plant = Plant(num, den, ts / self.ai_oversample,
                           profile=CONVERTERS.with_(ai_quantize=False))
        self.noise_std = float(noise_std)
        self.read_delay = float(read_delay)
        self.ripple = (float(ripple_amplitude), float(ripple_hz))
        self._ai_ts = float(ts) / self.ai_oversample
        self._ai_index = 0          # AI samples taken so far (the fake's sample clock)
        self.rng = np.random.default_rng(seed)
        self.ai_samples = 0
        self._u_period = 0.0        # the voltage over the period that ends at the next read
        self.fail_after = int(fail_after)
        self.fail_for = int(fail_for)
        self.ops = 0
        self.is_open = False
        self.x = self.plant.initial_state(1)
        self.u = 0.0
        self.writes: list[float] = []
        self.opens = 0
        self.closes = 0

    def _op(self, what: str) -> None:
        n = self.ops
        self.ops += 1
        if self.fail_after >= 0 and self.fail_after <= n < self.fail_after + self.fail_for:
            self.is_open = False
            raise DaqError(f'fake device error on {what} (operation {n})')

    def open(self) -> None:
        self._op('open')
        self.is_open = True
        self.opens += 1

    def write_voltage(self, u: float) -> None:
        if not self.is_open:
            raise DaqError('fake device not open')
        self._op('write')
        applied, _ = self.plant.command(np.array([float(u)]))
        self.u = float(applied[0])
        self.writes.append(float(u))

    def read_speed_volts(self) -> float:
        if not self.is_open:
            raise DaqError('fake device not open')
        self._op('read')
        if self.read_delay > 0.0:
            time.sleep(self.read_delay)
        cd = self.plant.model.cd
        n = self.ai_oversample
        if n == 1:
            samples = np.array([float((self.x @ cd)[0])])
            self.x = self.plant.advance(self.x, np.array([self.u]))
        else:
            samples = np.empty(n)
            u = np.array([self._u_period])
            for j in range(n):
                self.x = self.plant.advance(self.x, u)
                samples[j] = float((self.x @ cd)[0])
            self._u_period = self.u
        j0 = self._ai_index + (n > 1)
        self._ai_index += n
        amp, hz = self.ripple
        if amp > 0.0:
            t = (j0 + np.arange(n)) * self._ai_ts
            samples = samples + amp * np.sin(2.0 * math.pi * hz * t)
        if self.noise_std > 0.0:
            samples = samples + self.noise_std * self.rng.standard_normal(n)
        v, self.ai_samples = period_mean(samples, n)
        return v

    def close(self) -> None:
        if self.is_open:
            self.u = 0.0
            self.writes.append(0.0)
        self.is_open = False
        self.closes += 1


class NidaqmxBackend:
    """NI USB-6008 through the ``nidaqmx`` package (needs the NI-DAQmx runtime).

    Parameters
    ----------
    device : str
        NI-DAQmx device name, e.g. ``'Dev1'``.
    ao_channel, ai_channel : str
        Physical channels on the device, e.g. ``'ao0'`` and ``'ai0'``.
    ai_terminal : str
        One of ``TERMINAL_CONFIGS`` (the USB-6008 reaches +-10 V only differentially).
    ai_min, ai_max : float [V]
        Analog input range (default the drive profile's).
    ao_min, ao_max : float [V]
        Analog output range (default the drive profile's; USB-6008: 0..5 V).
    rate_hz : float > 0 [Hz]
        The bridge's loop rate (default the drive profile's).
    ai_oversample : int >= 0
        ``N > 1``: the AI task runs continuously on the device's sample clock at ``N *
        rate_hz`` (the USB-6008's AI is hardware-timed up to 10 kS/s) into a buffer of two
        seconds; each read takes every sample that arrived since the previous one (waiting
        for one, at most two periods, if none has) and returns the mean of the last ``N``.
        ``0`` or ``1``: one on-demand sample per read.
    """

    def __init__(self, device: str = 'Dev1', ao_channel: str = 'ao0', ai_channel: str = 'ai0',
                 ai_terminal: str = 'differential', ai_min: float = DRIVE.converters.ai_min,
                 ai_max: float = DRIVE.converters.ai_max, ao_min: float = DRIVE.u_min,
                 ao_max: float = DRIVE.u_max, rate_hz: float = DRIVE.rate_hz,
                 ai_oversample: int = 1) -> None:
        if ai_terminal not in TERMINAL_CONFIGS:
            raise ValueError(f'ai_terminal must be one of {TERMINAL_CONFIGS}, got {ai_terminal!r}')
        if not (math.isfinite(ai_min) and math.isfinite(ai_max) and ai_max > ai_min):
            raise ValueError(f'need ai_min < ai_max, got [{ai_min}, {ai_max}]')
        if not (math.isfinite(ao_min) and math.isfinite(ao_max) and ao_max > ao_min):
            raise ValueError(f'need ao_min < ao_max, got [{ao_min}, {ao_max}]')
        self.device = device
        self.ao_channel = ao_channel
        self.ai_channel = ai_channel
        self.ai_terminal = ai_terminal
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f'rate_hz must be > 0, got {rate_hz!r}')
        self.ai_range = (float(ai_min), float(ai_max))
        self.ao_range = (float(ao_min), float(ao_max))
        self.rate_hz = float(rate_hz)
        self.ai_oversample = max(int(ai_oversample), 1)
        self.ai_samples = 0
        self.ai_waits = 0           # reads that found no new sample and waited for one
        self._ai = None
        self._ao = None
        self._nidaqmx = None

    def _import(self):
        try:
            import nidaqmx
            import nidaqmx.system
        except ImportError as e:
            raise BackendUnavailable(f'the nidaqmx package is not installed ({e})') from None
        return nidaqmx

    def open(self) -> None:
        nidaqmx = self._nidaqmx = self._import()
        from nidaqmx.constants import TerminalConfiguration
        from nidaqmx.errors import DaqNotFoundError

        try:
            names = [d.name for d in nidaqmx.system.System.local().devices]
        except DaqNotFoundError:
            raise BackendUnavailable(
                'the NI-DAQmx runtime is not installed on this machine (the nidaqmx '
                'package needs it); use backend:=fake or the sim_plant node') from None
        except nidaqmx.errors.Error as e:
            raise BackendUnavailable(f'NI-DAQmx error listing devices: {e}') from None
        if self.device not in names:
            raise BackendUnavailable(
                f'NI-DAQmx device {self.device!r} not found (devices: {names or "none"})')
        term = {'differential': TerminalConfiguration.DIFF, 'rse': TerminalConfiguration.RSE,
                'nrse': TerminalConfiguration.NRSE,
                'pseudodifferential': TerminalConfiguration.PSEUDO_DIFF}[self.ai_terminal]
        try:
            self._ai = nidaqmx.Task()
            self._ai.ai_channels.add_ai_voltage_chan(
                f'{self.device}/{self.ai_channel}', terminal_config=term,
                min_val=self.ai_range[0], max_val=self.ai_range[1])
            if self.ai_oversample > 1:
                from nidaqmx.constants import AcquisitionType

                clock = ai_clock_rate(self.ai_oversample, self.rate_hz)
                self._ai.timing.cfg_samp_clk_timing(
                    clock, sample_mode=AcquisitionType.CONTINUOUS,
                    samps_per_chan=max(int(math.ceil(2.0 * clock)), 2 * self.ai_oversample))
                self._ai.start()
            self._ao = nidaqmx.Task()
            self._ao.ao_channels.add_ao_voltage_chan(
                f'{self.device}/{self.ao_channel}', min_val=self.ao_range[0],
                max_val=self.ao_range[1])
            self._ao.write(min(max(0.0, self.ao_range[0]), self.ao_range[1]))
        except nidaqmx.errors.Error as e:
            self.close()
            raise DaqError(f'NI-DAQmx error opening {self.device}: {e}') from None

    def write_voltage(self, u: float) -> None:
        if self._ao is None:
            raise DaqError('analog output not open')
        try:
            self._ao.write(float(u))
        except self._nidaqmx.errors.Error as e:
            raise DaqError(f'NI-DAQmx write failed: {e}') from None

    def read_speed_volts(self) -> float:
        if self._ai is None:
            raise DaqError('analog input not open')
        n = self.ai_oversample
        try:
            if n == 1:
                self.ai_samples = 1
                return float(self._ai.read())
            from nidaqmx.constants import READ_ALL_AVAILABLE

            if self._ai.in_stream.avail_samp_per_chan > 0:
                data = self._ai.read(number_of_samples_per_channel=READ_ALL_AVAILABLE,
                                     timeout=0.0)
            else:
                # nothing new since the previous read (USB delivers in blocks): wait for one
                self.ai_waits += 1
                data = self._ai.read(number_of_samples_per_channel=1,
                                     timeout=2.0 / self.rate_hz)
        except self._nidaqmx.errors.Error as e:
            raise DaqError(f'NI-DAQmx read failed: {e}') from None
        v, self.ai_samples = period_mean(data, n)
        if self.ai_samples == 0:
            raise DaqError('NI-DAQmx read returned no sample')
        return v

    def close(self) -> None:
        for attr in ('_ao', '_ai'):
            task = getattr(self, attr)
            if task is None:
                continue
            try:
                if attr == '_ao':
                    task.write(min(max(0.0, self.ao_range[0]), self.ao_range[1]))
            except Exception:  # noqa: BLE001 - device may be gone; closing is best effort
                pass
            try:
                task.close()
            except Exception:  # noqa: BLE001
                pass
            setattr(self, attr, None)


def make_backend(name: str, **kwargs) -> DaqBackend:
    """Backend by name: ``'nidaqmx'`` or ``'fake'`` (keyword arguments as the classes take)."""
    if name == 'nidaqmx':
        return NidaqmxBackend(**kwargs)
    if name == 'fake':
        return FakeBackend(**kwargs)
    raise ValueError(f"backend must be 'nidaqmx' or 'fake', got {name!r}")
