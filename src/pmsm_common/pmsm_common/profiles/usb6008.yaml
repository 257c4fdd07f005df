# Drive profile: one rig, chosen once for the whole graph (pmsm_common.drive.load_profile).
# The values every node, the tuner, identification, the CLI and the report take.
name: usb6008
description: >-
  The paper's rig: SEW MOVIDRIVE B, analog speed setpoint and analog speed output, through an
  NI USB-6008 (software-timed analog output over full-speed USB) at 100 Hz.
# loop rate [Hz]: one speed sample and one command per period.
# 100 Hz: the USB-6008 updates its analog output on demand only, at most 150 Hz (NI spec); each
# period costs a read and a write transaction over full-speed USB (1 ms frames), so 150 Hz would
# leave no slack for the host's jitter. The plant's poles are at 23.6 Hz (wn = 148 rad/s,
# zeta 0.31): at 100 Hz (Nyquist 50 Hz) the loop closes with margin at a bandwidth of a few Hz,
# with the I/O delay below in the tuner's model.
rate_hz: 100.0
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
  device: NI USB-6008 (software-timed AO, full-speed USB)
  ao_timing: software
  # NI USB-6008/6009 User Guide and Specifications: AO maximum update rate 150 Hz,
  # software-timed; AI maximum sampling rate 10 kS/s aggregate (USB-6008)
  ao_max_rate_hz: 150.0
  ai_max_rate_hz: 10000.0
  # an on-demand AI read and an AO write, one full-speed USB transaction each (1 ms frames),
  # plus the host's computation: 2 ms mean, spread +-1 ms. An estimate: daq_bridge measures
  # its own read and write times on ~/status; put the rig's figure here.
  io_delay_s: 0.002
  io_jitter_s: 0.001
  source: >-
    NI USB-6008/6009 User Guide and Specifications (rate limits); io_delay_s estimated from the
    USB frame time, to be replaced by daq_bridge's measured io time on the rig
