# recorder (pmsm_bags): topics -> a rosbag2 directory with MCAP storage. See doc/bags.md.
/**/recorder:
  ros__parameters:
    # topics to record (absolute names); the known ones are subscribed at once (reliable),
    # others when they appear on the graph. Never-seen topics are listed with 0 messages.
    topics:
      - /pmsm/speed
      - /pmsm/voltage_command
      - /pmsm/speed_reference
      - /pmsm/load_torque
      - /pmsm/sim_plant/applied_voltage
      - /pmsm/fstpid_controller/state
      - /pmsm/sim_plant/status
      - /pmsm/daq_bridge/status
      - /diagnostics
      - /clock
      - /parameter_events
    # also record every other /pmsm topic that appears
    record_all_pmsm: true
    # bag directory; empty: bags/run_<UTC time> (relative to the working directory)
    output: ''
    # chunks are closed at least this often [s]: a SIGKILL loses at most about this much
    flush_interval: 0.5
    # graph poll for new topics and for the controller [s]
    discovery_period: 0.5
    # subscription queue depth
    queue_depth: 1000
    # on SIGINT/SIGTERM: messages taken until none came for drain_quiet [s], at most drain_max [s]
    drain_quiet: 0.2
    drain_max: 0.5
    # Python's GIL switch interval in this process [s]: the longest a message callback (its
    # receive time is the log time) waits while the writer thread closes a chunk
    gil_switch_interval: 0.0002
    # events: EventsExecutor (fast; publish time = receive time); single: SingleThreadedExecutor
    # (the publishers' source timestamps recorded as publish time, about 3x the CPU)
    executor: events
    # node whose full parameter set is written once into /parameter_events when it appears
    controller: /pmsm/fstpid_controller
    # real-time settings of every thread of the process, applied at start (doc/realtime.md);
    # with a SCHED_FIFO loop give the recorder a priority below the loop's, or its receive
    # times (the bag's log times) wait behind the loop
    rt:
      policy: other                     # other | fifo | rr
      priority: 0                       # 1..99 with fifo / rr
      lock_memory: false                # mlockall (needs a memlock limit)
      cpu_affinity: [-1]                # CPUs; [-1] = any
