# fstpid_controller (pmsm_controller): parameters and their defaults (the node's PARAMS, in
# declaration order; a test compares them). Units SI: gains act on the speed error in rad/s
# and give volts. See doc/controller.md for the equations.
/**/fstpid_controller:
  ros__parameters:
    # drive values (rate, limits, speed_per_volt) come from the drive profile
    kp: 0.05               # V s/rad, proportional gain (set by the ACS tuner)
    ki: 1.0                # V/rad, integral gain (0: no integral action)
    kd: 0.0                # V s^2/rad, derivative gain
    mode: pid              # off | a controller type of pmsm_controller.controllers (pid, fstpid)
    ke: 0.015915494309189534   # s/rad, fuzzy error normalizing gain (1 / (20 pi))
    kde: 0.001             # s^2/rad, fuzzy error-rate normalizing gain
    kp1_scale: 1.0         # output scaling of the fuzzy Kp1 about 1 (1: the rules file, 0: PID)
    ki1_scale: 1.0         # output scaling of the fuzzy Ki1 about 1 (1: the rules file, 0: PID)
    kd1_scale: 1.0         # output scaling of the fuzzy Kd1 about 1 (1: the rules file, 0: PID)
    d_filter_tau: 0.002    # s, derivative filter time constant (0 = unfiltered)
    derivative_on: measurement   # measurement | error
    anti_windup: back_calculation  # back_calculation | conditional_integration | none
    tracking_tau: 0.02     # s, back-calculation tracking time constant (0: from the gains)
    stale_timeout: 0.1     # s, no valid speed sample for this long -> 0 V, stale flag
    max_dt: 0.05           # s, a larger stamp difference is a gap (dt = 1 / rate_hz)
    rules_file: ''         # read-only, '' = packaged pmsm_controller/data/fstpid_rules.yaml
    setpoint_weight: 1.0   # b: P acts on b r - y (1: the error, 0: the measurement)
    d_setpoint_weight: 0.0 # c: D acts on c r - y with derivative_on measurement
    i_deadband: 0.0        # rad/s, no integration while |error| <= this (0: none)
    reset_keeps_integral: false   # ~/reset keeps the integral term
    state_decimation: 10   # publish ~/state every N samples (and on every new reference)
    view_rate_hz: 100.0    # the twin voltage_command/view for the live view [Hz] (sent while read; 0: none)
    # read-only: the plant waits for each answer (graph.yaml sets it with a lockstep plant);
    # a hold's 0 V then answers the samples, no command of its own goes out
    lockstep: false
    executor: events       # read-only: events | single
    # the only nodes that may publish speed (doc/safety.md): the simulated or the real drive;
    # any other publisher -> stale, 0 V until it is gone ([''] = no check)
    plants: [sim_plant, daq_bridge]
    # real-time settings (read-only, applied at start; a refused one is logged;
    # doc/realtime.md says what a fifo priority bounds and what not)
    rt:
      policy: other        # other | fifo | rr
      priority: 0          # 1..99 with fifo / rr
      lock_memory: false   # mlockall at start
      cpu_affinity: [-1]   # CPUs the threads may run on; [-1] = any
      # process: every thread (the middleware's and the executor's carry the samples in);
      # watchdog: the stale watchdog's thread only
      threads: process
