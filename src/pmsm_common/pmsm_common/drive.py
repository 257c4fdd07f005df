"""The drive profile: what the rig is, defined once for the whole workspace.

A profile is one YAML file (``pmsm_common/profiles/<name>.yaml``, or any path) holding the loop
rate, the speed scaling of the drive's analog speed signal, the DAQ's converter ranges and
resolution, the nominal drive model (command V to speed-signal V) and the motor data. Every
node, the tuner, identification, the CLI and the report take these values from here::

    from pmsm_common.drive import DRIVE           # the default profile
    DRIVE.rate_hz, DRIVE.ts, DRIVE.speed_per_volt, DRIVE.u_min, DRIVE.u_max
    DRIVE.model.num, DRIVE.model.den              # speed-V per V (paper Table 1)
    DRIVE.model_rad()                             # (num, den) in rad/s per V
    DRIVE.load_gain                               # load torque referred to the input [V/(N m)]
    load_profile('fast_daq')                      # by name, or by path

Speeds on the wire are rad/s: ``omega = v_speed * speed_per_volt``; the default 10 pi rad/s
per V maps 10 V to 3000 rpm, so the paper's "speed = 2 V" is 20 pi rad/s (600 rpm).

Load gain ``g_L`` [V per N m] (paper Table 3). Motor and gear referred to the motor shaft have
viscous damping ``B = B_m + B_g / N^2``. A steady load torque ``T_L`` lowers the shaft speed by
``T_L / B`` [rad/s]; the model's static gain ``G0 = num[-1] / den[-1]`` speed-V per V is
``G0 * speed_per_volt`` rad/s per command volt, so the input voltage that gives the same
steady speed drop is ``g_L = 1 / (B * G0 * speed_per_volt)``.

That is where the load meets the Table 1 plant (the LTI sim_plant): at the command, so the
outer speed controller's integrator must take it up. A drive in speed mode (the MOVIDRIVE
with its analog input as the speed setpoint, the physical drive model) closes its own PI speed
loop: its integrator takes the load up, and the command-to-speed path sees a short transient
only (on the physical drive model a 0.5 N m step: 2 rad/s for 18 ms) and no steady change.
:data:`LOAD_PATHS` names the two; :func:`referred_load_gain` is the gain the tuner's model
gives the load on each (0 for ``'drive'``), :func:`plant_load_path` the path of a plant kind,
:func:`plant_load_gain` both for a model in rad/s per V.
"""

from __future__ import annotations

import math
import os
from dataclasses import MISSING, dataclass, fields
from pathlib import Path

import yaml

__all__ = ['Converters', 'NominalModel', 'MotorData', 'Timing', 'DriveProfile', 'ProfileError',
           'PROFILE_DIR', 'DEFAULT_PROFILE', 'PROFILE_ENV', 'profile_names', 'load_profile',
           'active_profile_name', 'node_parameters', 'wildcard_params_text', 'DRIVE',
           'LOAD_PATHS', 'load_gain', 'referred_load_gain', 'plant_load_path',
           'plant_load_gain']

PROFILE_DIR = Path(__file__).resolve().parent / 'profiles'
DEFAULT_PROFILE = 'fast_daq'
"""Name of the profile used when none is chosen (``PMSM_PROFILE`` overrides it)."""
PROFILE_ENV = 'PMSM_PROFILE'
"""Environment variable naming the active profile (a packaged name or a YAML path): read once,
when this module is first imported, so every process of a graph started with it set (``pmsm
launch --profile``, the launch files' ``profile:=``) runs on the same profile."""


class ProfileError(ValueError):
    """A drive profile that cannot be read or is not valid (one line, names the file)."""


def _finite(name: str, v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ProfileError(f'{name}: need a number, got {v!r}') from None
    if not math.isfinite(x):
        raise ProfileError(f'{name}: must be finite, got {v!r}')
    return x


@dataclass(frozen=True)
class Converters:
    """DAQ converters: analog output (the drive's setpoint) and analog input (its speed
    signal), ranges [V] and resolutions [bit]."""

    ao_min: float
    ao_max: float
    ao_bits: int
    ai_min: float
    ai_max: float
    ai_bits: int

    def __post_init__(self) -> None:
        for f in ('ao_min', 'ao_max', 'ai_min', 'ai_max'):
            _finite(f'converters.{f}', getattr(self, f))
        if not self.ao_max > self.ao_min:
            raise ProfileError(f'converters: ao_max ({self.ao_max}) must exceed ao_min '
                               f'({self.ao_min})')
        if not self.ai_max > self.ai_min:
            raise ProfileError(f'converters: ai_max ({self.ai_max}) must exceed ai_min '
                               f'({self.ai_min})')
        for f in ('ao_bits', 'ai_bits'):
            b = getattr(self, f)
            if isinstance(b, bool) or not isinstance(b, int) or not 1 <= b <= 32:
                raise ProfileError(f'converters.{f}: need an integer 1..32, got {b!r}')

    @property
    def ao_lsb(self) -> float:
        """DAC step [V] (unipolar, end codes exact)."""
        return (self.ao_max - self.ao_min) / (2**self.ao_bits - 1)

    @property
    def ai_lsb(self) -> float:
        """ADC step [V] (bipolar, 0 V exact)."""
        return (self.ai_max - self.ai_min) / 2**self.ai_bits


@dataclass(frozen=True)
class NominalModel:
    """Nominal drive model ``num(s) / den(s)``, command V to speed-signal V."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    source: str = ''

    def __post_init__(self) -> None:
        num = tuple(_finite('model.num', v) for v in self.num)
        den = tuple(_finite('model.den', v) for v in self.den)
        if not num or not den or den[0] == 0.0 or len(num) > len(den):
            raise ProfileError('model: need a proper transfer function (den[0] != 0, '
                               'len(num) <= len(den))')
        object.__setattr__(self, 'num', num)
        object.__setattr__(self, 'den', den)

    @property
    def static_gain(self) -> float:
        """``G0 = num[-1] / den[-1]`` [speed-V per V] (inf with a pole at the origin)."""
        return self.num[-1] / self.den[-1] if self.den[-1] != 0.0 else math.inf


@dataclass(frozen=True)
class MotorData:
    """Motor and gear data (paper, appendix Table 3), SI units."""

    kt: float       # torque constant [N m / A]
    ra: float       # phase resistance [ohm]
    la: float       # phase inductance [H]
    jm: float       # motor (and brake) inertia [kg m^2]
    bm: float       # motor viscous damping [N m s / rad]
    jg: float       # gear inertia referred to the motor shaft [kg m^2]
    bg: float       # gear viscous damping at the output shaft [N m s / rad]
    n: float        # gear reduction ratio [-]

    def __post_init__(self) -> None:
        for f in fields(self):
            if not _finite(f'motor.{f.name}', getattr(self, f.name)) > 0.0:
                raise ProfileError(f'motor.{f.name}: must be > 0')

    @property
    def damping(self) -> float:
        """Viscous damping referred to the motor shaft ``B_m + B_g / N^2`` [N m s/rad]."""
        return self.bm + self.bg / self.n**2

    @property
    def inertia(self) -> float:
        """Inertia referred to the motor shaft ``J_m + J_g`` [kg m^2]."""
        return self.jm + self.jg


@dataclass(frozen=True)
class Timing:
    """What the DAQ can do in time, and the I/O delay of the loop through it.

    Attributes
    ----------
    device : str
        The DAQ (and how it is timed), for the log and the report.
    ao_timing : {'software', 'hardware'}
        How the analog output is updated: on demand by the host (``software``: every update
        is one USB transaction), or from a sample clock.
    ao_max_rate_hz : float > 0 [Hz]
        Highest analog-output update rate the device supports: the highest loop rate.
    ai_max_rate_hz : float > 0 [Hz]
        Highest analog-input sample rate (aggregate).
    io_delay_s : float >= 0 [s]
        Mean delay from the instant the speed is sampled to the instant the command computed
        from it reaches the drive's input (read transfer, computation, write transfer). The
        plant sees the command of sample ``k`` from ``t_k + io_delay_s`` on.
    io_jitter_s : float >= 0 [s]
        Half-width of the spread of that delay (uniform), ``<= io_delay_s``.
    source : str
        Where the figures come from.
    """

    device: str
    ao_timing: str
    ao_max_rate_hz: float
    ai_max_rate_hz: float
    io_delay_s: float = 0.0
    io_jitter_s: float = 0.0
    source: str = ''

    def __post_init__(self) -> None:
        if self.ao_timing not in ('software', 'hardware'):
            raise ProfileError(f"timing.ao_timing: 'software' or 'hardware', got "
                               f'{self.ao_timing!r}')
        for f in ('ao_max_rate_hz', 'ai_max_rate_hz'):
            if not _finite(f'timing.{f}', getattr(self, f)) > 0.0:
                raise ProfileError(f'timing.{f}: must be > 0')
        for f in ('io_delay_s', 'io_jitter_s'):
            if not _finite(f'timing.{f}', getattr(self, f)) >= 0.0:
                raise ProfileError(f'timing.{f}: must be >= 0')
        if self.io_jitter_s > self.io_delay_s:
            raise ProfileError(f'timing.io_jitter_s ({self.io_jitter_s}) must not exceed '
                               f'io_delay_s ({self.io_delay_s})')
        object.__setattr__(self, 'device', str(self.device))
        object.__setattr__(self, 'source', str(self.source).strip())

    @property
    def max_rate_hz(self) -> float:
        """Highest loop rate the device supports: one AI sample and one AO update a period."""
        return min(self.ao_max_rate_hz, self.ai_max_rate_hz)


@dataclass(frozen=True)
class DriveProfile:
    """One rig: loop rate, speed scaling, converters, nominal model and motor.

    Parameters
    ----------
    name : str
    rate_hz : float > 0 [Hz]
        Loop rate: one speed sample and one command per period.
    speed_per_volt : float > 0 [rad/s per V]
        Scaling of the drive's analog speed signal.
    converters : Converters
    model : NominalModel
        Command V to speed-signal V.
    motor : MotorData
    timing : Timing
        The DAQ's rate limits and the loop's I/O delay.
    description : str
    path : str
        The file it was read from ('' when built in code).
    """

    name: str
    rate_hz: float
    speed_per_volt: float
    converters: Converters
    model: NominalModel
    motor: MotorData
    timing: Timing
    description: str = ''
    path: str = ''

    def __post_init__(self) -> None:
        if not _finite('rate_hz', self.rate_hz) > 0.0:
            raise ProfileError(f'rate_hz: must be > 0, got {self.rate_hz!r}')
        if self.rate_hz > self.timing.max_rate_hz:
            raise ProfileError(f'rate_hz {self.rate_hz:g} Hz exceeds what {self.timing.device} '
                               f'supports ({self.timing.max_rate_hz:g} Hz)')
        if not _finite('speed_per_volt', self.speed_per_volt) > 0.0:
            raise ProfileError(f'speed_per_volt: must be > 0, got {self.speed_per_volt!r}')

    # -- derived values (never stored twice) ---------------------------------------------
    @property
    def ts(self) -> float:
        """Loop period ``1 / rate_hz`` [s]."""
        return 1.0 / self.rate_hz

    @property
    def u_min(self) -> float:
        """Lowest command the plant accepts [V] (the DAC range)."""
        return self.converters.ao_min

    @property
    def u_max(self) -> float:
        """Highest command the plant accepts [V]."""
        return self.converters.ao_max

    @property
    def u_range(self) -> tuple[float, float]:
        return (self.converters.ao_min, self.converters.ao_max)

    @property
    def max_speed(self) -> float:
        """Largest speed the ADC can report, ``ai_max * speed_per_volt`` [rad/s]."""
        return self.converters.ai_max * self.speed_per_volt

    @property
    def io_delay_samples(self) -> float:
        """The loop's mean I/O delay in periods ``io_delay_s * rate_hz`` (fractional)."""
        return self.timing.io_delay_s * self.rate_hz

    def model_rad(self) -> tuple[list[float], list[float]]:
        """The nominal model in rad/s per command V: ``(num * speed_per_volt, den)``."""
        return ([v * self.speed_per_volt for v in self.model.num], list(self.model.den))

    @property
    def load_gain(self) -> float:
        """Load torque referred to the drive input ``1 / (B G0 speed_per_volt)`` [V/(N m)]."""
        return load_gain(self.model.num, self.model.den, self.speed_per_volt, self.motor)

    def speed_volts_to_rad_s(self, v):
        """Speed signal [V] to rad/s (scalars or numpy arrays)."""
        return v * self.speed_per_volt

    def rad_s_to_speed_volts(self, omega):
        """rad/s to the drive's speed signal [V]."""
        return omega / self.speed_per_volt


def load_gain(num, den, speed_per_volt: float, motor: MotorData) -> float:
    """Load torque to equivalent input voltage ``g_L = 1 / (B G0 speed_per_volt)`` [V/(N m)].

    Raises
    ------
    ValueError
        The model has no finite, non-zero static gain (a pole or zero at the origin).
    """
    g0 = float(num[-1]) / float(den[-1]) if float(den[-1]) != 0.0 else math.inf
    if not (math.isfinite(g0) and g0 != 0.0):
        raise ValueError(f'model static gain is {g0}: give load_gain explicitly')
    return 1.0 / (motor.damping * abs(g0) * float(speed_per_volt))


LOAD_PATHS = ('command', 'drive')
"""Where a load torque reaches the loop the tuner models (module docstring): ``'command'``
(referred to the command through :func:`load_gain`: the LTI plant) or ``'drive'`` (the drive's
own speed controller takes it up: the physical drive model, the real drive in speed mode)."""

_PLANT_LOAD_PATHS = {'lti': 'command', 'physical': 'drive', 'daq_bridge': 'drive'}


def plant_load_path(kind: str) -> str:
    """The :data:`LOAD_PATHS` entry of a plant: ``'lti'`` (sim_plant's Table 1 model),
    ``'physical'`` (sim_plant's physical drive model) or ``'daq_bridge'`` (the real drive)."""
    try:
        return _PLANT_LOAD_PATHS[kind]
    except KeyError:
        raise ValueError(f'unknown plant {kind!r} (known: '
                         f'{", ".join(sorted(_PLANT_LOAD_PATHS))})') from None


def referred_load_gain(load_path: str, num, den, speed_per_volt: float,
                       motor: MotorData) -> float:
    """The load gain [V/(N m)] of the tuner's model on ``load_path``: :func:`load_gain` of
    the model ``num / den`` (speed-V per V) at the command, 0 where the drive takes the load
    up itself."""
    if load_path not in LOAD_PATHS:
        raise ValueError(f'load path must be one of {LOAD_PATHS}, got {load_path!r}')
    return 0.0 if load_path == 'drive' else load_gain(num, den, speed_per_volt, motor)


def plant_load_gain(kind: str, num_rad, den, speed_per_volt: float, motor: MotorData) -> float:
    """The load gain [V/(N m)] of a model ``num_rad / den`` in rad/s per command V (an
    identified model, as the tuner takes it) on the load path of the plant ``kind``
    (:func:`plant_load_path`, :func:`referred_load_gain`)."""
    return referred_load_gain(plant_load_path(kind), [x / speed_per_volt for x in num_rad],
                              den, speed_per_volt, motor)


def profile_names() -> list[str]:
    """Names of the packaged profiles."""
    return sorted(p.stem for p in PROFILE_DIR.glob('*.yaml'))


def _section(cls, data, where: str):
    if not isinstance(data, dict):
        raise ProfileError(f'{where}: need a mapping, got {type(data).__name__}')
    known = {f.name for f in fields(cls)}
    extra = sorted(set(data) - known)
    if extra:
        raise ProfileError(f'{where}: unknown key {extra[0]!r} '
                           f'(known: {", ".join(sorted(known))})')
    required = {f.name for f in fields(cls) if f.default is MISSING}
    missing = sorted(required - set(data))
    if missing:
        raise ProfileError(f'{where}: missing key {missing[0]!r}')
    return cls(**data)


def load_profile(name_or_path: str | os.PathLike | None = None) -> DriveProfile:
    """Read a drive profile: a packaged name (see :func:`profile_names`) or a YAML path.

    ``None`` takes the active profile: ``$PMSM_PROFILE`` if set, else :data:`DEFAULT_PROFILE`.

    Raises
    ------
    ProfileError
        Unknown name, unreadable or malformed file, or invalid values (one line).
    """
    if name_or_path is None or name_or_path == '':
        name_or_path = active_profile_name()
    s = str(name_or_path)
    by_path = s.endswith(('.yaml', '.yml')) or os.sep in s
    path = Path(s) if by_path else PROFILE_DIR / f'{s}.yaml'
    if not path.is_file():
        raise ProfileError(f'drive profile {s!r} not found (packaged: '
                           f'{", ".join(profile_names())}; or give a .yaml path)')
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ProfileError(f'{path}: cannot read the drive profile: {str(exc).splitlines()[0]}') \
            from None
    if not isinstance(data, dict):
        raise ProfileError(f'{path}: a drive profile is a mapping')
    try:
        model = data.get('model') or {}
        if isinstance(model, dict):
            model = {k: (tuple(v) if k in ('num', 'den') and isinstance(v, list) else v)
                     for k, v in model.items()}
        known = {'name', 'description', 'rate_hz', 'speed_per_volt', 'converters', 'model',
                 'motor', 'timing'}
        extra = sorted(set(data) - known)
        if extra:
            raise ProfileError(f'unknown key {extra[0]!r}')
        for key in ('rate_hz', 'speed_per_volt', 'converters', 'model', 'motor', 'timing'):
            if key not in data:
                raise ProfileError(f'missing key {key!r}')
        return DriveProfile(
            name=str(data.get('name', path.stem)), rate_hz=data['rate_hz'],
            speed_per_volt=data['speed_per_volt'],
            converters=_section(Converters, data['converters'], 'converters'),
            model=_section(NominalModel, model, 'model'),
            motor=_section(MotorData, data['motor'], 'motor'),
            timing=_section(Timing, data['timing'], 'timing'),
            description=str(data.get('description', '')).strip(), path=str(path))
    except (ProfileError, TypeError) as exc:
        raise ProfileError(f'{path}: {exc}') from None


def node_parameters(profile: DriveProfile) -> dict[str, object]:
    """The profile's values under the parameter names the nodes declare them with.

    Every node takes these defaults from :data:`DRIVE`; this mapping is what a ``/**`` wildcard
    parameter file gives a node started without ``$PMSM_PROFILE`` (:func:`wildcard_params_text`).
    A node ignores the names it does not declare.
    """
    d = profile
    return {
        'rate_hz': d.rate_hz, 'speed_per_volt': d.speed_per_volt,
        'u_min': d.u_min, 'u_max': d.u_max, 'max_speed': d.max_speed,
        'num': list(d.model.num), 'den': list(d.model.den),
        'i_min': -(d.u_max - d.u_min), 'i_max': d.u_max - d.u_min,
        'io_delay': d.timing.io_delay_s, 'io_jitter': d.timing.io_jitter_s,
        'max_rate_hz': d.timing.max_rate_hz, 'ai_max_rate_hz': d.timing.ai_max_rate_hz,
        'loop.ts': d.ts, 'loop.u_min': d.u_min, 'loop.u_max': d.u_max,
        'loop.io_delay': d.timing.io_delay_s,
    }


def wildcard_params_text(profile: DriveProfile) -> str:
    """A ROS 2 parameter file (``/**``: every node) holding :func:`node_parameters`."""
    head = (f'# Drive profile {profile.name!r} as node parameters, for nodes started without\n'
            f'# ${PROFILE_ENV} ({PROFILE_ENV}={profile.name} gives the same values).\n'
            f'# Generated from pmsm_common/profiles/{profile.name}.yaml by\n'
            '# pmsm_common.drive.wildcard_params_text; test/test_config_defaults.py checks that\n'
            '# it is current.\n')
    return head + yaml.safe_dump({'/**': {'ros__parameters': node_parameters(profile)}},
                                 sort_keys=False, default_flow_style=None)


def active_profile_name() -> str:
    """The profile this process runs on: ``$PMSM_PROFILE`` if set, else :data:`DEFAULT_PROFILE`."""
    return os.environ.get(PROFILE_ENV, '').strip() or DEFAULT_PROFILE


def _load_active() -> DriveProfile:
    try:
        return load_profile(None)
    except ProfileError as exc:
        # A bad $PMSM_PROFILE must not surface as an import traceback in every node.
        raise SystemExit(f'{PROFILE_ENV}: {exc}') from None


DRIVE: DriveProfile = _load_active()
"""The active drive profile: ``$PMSM_PROFILE`` when this module was first imported, else the
packaged ``fast_daq``. Every node's defaults, the tuner's loop, identification, the CLI and the
report read it."""
