# Drive profile: one rig, chosen once for the whole graph (pmsm_common.drive.load_profile).
# The values every node, the tuner, identification, the CLI and the report take.
name: fast_daq
description: >-
  SEW MOVIDRIVE B with its analog speed setpoint and analog speed output, on a hardware-timed
  DAQ at 1 kHz with the NI USB-6008's converter ranges and resolution (a PCIe or hardware-timed
  single-point device; not the USB-6008, whose output cannot update at 1 kHz: see usb6008).
# loop rate [Hz]: one speed sample and one command per period
rate_hz: 1000.0
# the drive's analog speed signal: omega [rad/s] = v [V] * speed_per_volt (10 pi: 10 V = 3000 rpm)
speed_per_volt: 31.41592653589793
converters:
  # analog output (drive setpoint): range [V] and resolution [bit]; end codes exact
  ao_min: 0.0
  ao_max: 5.0
  ao_bits: 12
  # analog input (drive speed output), differential: range [V] and resolution [bit]
  ai_min: -10.0
  ai_max: 10.0
  ai_bits: 12
# nominal drive model, command V -> speed-signal V (paper, eq. 3 and Table 1)
model:
  num: [21440.0]
  den: [1.0, 92.0, 22044.0]
  source: paper Table 1 (identified tf3 model)
# motor and gear (paper, appendix Table 3), SI units
motor:
  kt: 0.61        # torque constant [N m / A]
  ra: 5.7         # phase resistance [ohm]
  la: 0.0097      # phase inductance [H]
  jm: 0.85e-4     # motor (and brake) inertia [kg m^2]
  bm: 3.5e-4      # motor viscous damping [N m s / rad]
  jg: 0.12e-4     # gear inertia referred to the motor shaft [kg m^2]
  bg: 509.0       # gear viscous damping at the output shaft [N m s / rad]
  n: 105.28       # gear reduction ratio [-]
# the DAQ's timing: rate limits and the loop's I/O delay (sample to command at the drive)
timing:
  device: hardware-timed DAQ (hardware-timed single point, 1 kHz)
  ao_timing: hardware
  ao_max_rate_hz: 10000.0
  ai_max_rate_hz: 10000.0
  # the command of sample k reaches the drive within the same period: no modelled delay
  io_delay_s: 0.0
  io_jitter_s: 0.0
  source: >-
    idealized fast DAQ (the behaviour of the 1 kHz loop without I/O delay); use it to compare
    the paper's 1 kHz results, not to predict the USB-6008 rig
