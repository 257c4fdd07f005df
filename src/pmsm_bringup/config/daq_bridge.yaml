# daq_bridge (pmsm_daq_bridge): the real drive through an NI USB-6008. See doc/plant.md.
/**/daq_bridge:
  ros__parameters:
    # decimated twins <topic>/view of the loop topics for the live view [Hz] (published
    # only while the view reads them; 0: none, the view then reads the topics)
    view_rate_hz: 100.0
    # drive values (rate, limits, device rate limits, speed_per_volt) come from the drive
    # profile
    backend: nidaqmx          # or fake (a simulated device, for tests)
    device: Dev1
    ao_channel: ao0           # to the MOVIDRIVE analog speed setpoint
    ai_channel: ai0           # from the MOVIDRIVE analog speed output
    ai_terminal: differential # differential | rse | nrse | pseudodifferential
    ai_min: -10.0
    ai_max: 10.0
    max_speed: 314.1592653589793
    allow_beyond_device_limit: false  # true: run a rate_hz beyond the device's (a warning)
    ai_oversample: 1          # N > 1: mean of N samples a period of a clocked AI task
    command_timeout: 0.2
    reconnect_period: 1.0
    executor: events
    late_tolerance: 0.5       # a device write later than this part of a period is late
    status_period: 1.0        # s between ~/status reports
    # the only nodes that may publish voltage_command (doc/safety.md): the controller and the
    # identification's experiment; any other publisher -> 0 V until it is gone ([''] = no check)
    commanders: [fstpid_controller, identification_loop]
    # the loop thread's real-time settings, applied at start; refused ones are logged and
    # reported on ~/status (doc/realtime.md)
    rt:
      policy: other           # other | fifo | rr
      priority: 0             # 1..99 with fifo / rr
      lock_memory: false      # mlockall (needs a memlock limit)
      cpu_affinity: [-1]      # CPUs of the loop thread; [-1] = any
      # process: every thread (the middleware's and the executor's take the commands in);
      # loop: the loop thread only
      threads: process
