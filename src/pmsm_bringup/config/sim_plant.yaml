# sim_plant (pmsm_daq_bridge): the simulated drive. See doc/plant.md for every parameter.
/**/sim_plant:
  ros__parameters:
    # decimated twins <topic>/view of the loop topics for the live view [Hz] (published
    # only while the view reads them; 0: none, the view then reads the topics)
    view_rate_hz: 100.0
    # wall (real time) or lockstep (deterministic, publishes /clock); fixed at start
    clock: wall
    # lti: the num/den model below; physical: PMSM, drive loops, friction (doc/plant.md)
    model: lti
    physical_drive: ''                  # model physical: parameter YAML ('' = packaged)
    load_inertia_scale: 1.0             # model physical: load inertia x this (settable)
    # The loop rate, the model (num, den), speed_per_volt, the command limits u_min/u_max and
    # max_speed come from the drive profile (pmsm_common/profiles/*.yaml), not from this file.
    # the converters of the drive profile (USB-6008: AO 0..5 V 12 bit, AI +-10 V 12 bit)
    dac_quantization: true
    adc_quantization: true
    load_gain: -1.0                     # V per N m; -1 = derived (0.7073, doc/plant.md)
    noise_std: 0.0                      # speed-V
    seed: 0
    # the I/O delay (io_delay, io_jitter) is the drive profile's timing; its jitter's seed:
    io_seed: 0
    command_timeout: 0.1                # s (sample time in lockstep)
    hold_timeout: 1.0                   # s of wall time, lockstep only
    wait_for_peers: true
    paused: false
    pause_at: -1.0
    executor: events
    wall_loop: timer                    # measured better than thread here (doc/plant.md)
    late_tolerance: 0.5                 # wall: a sample later than this part of a period is late
    status_period: 1.0                  # s between ~/status reports
    # the only nodes that may publish voltage_command (doc/safety.md): the controller and the
    # identification's experiment; any other publisher -> 0 V until it is gone ([''] = no check)
    commanders: [fstpid_controller, identification_loop]
    # the loop thread's real-time settings (wall_loop thread, and the composed pmsm_loop),
    # applied at start; refused ones are logged and reported on ~/status (doc/realtime.md)
    rt:
      policy: other                     # other | fifo | rr
      priority: 0                       # 1..99 with fifo / rr
      lock_memory: false                # mlockall (needs a memlock limit)
      cpu_affinity: [-1]                # CPUs of the loop thread; [-1] = any
      # process: every thread (the middleware's and the executor's take the commands in);
      # loop: the loop thread only
      threads: process
