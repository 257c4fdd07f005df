# view (pmsm_bags): the live view, a Foxglove WebSocket server. Started by `pmsm launch --view`
# and by the launch files' view:=true; open config/foxglove_layout.json in Foxglove (README).
/**/view:
  ros__parameters:
    # address to serve on: 127.0.0.1 = this machine only; 0.0.0.0 = every interface
    host: 127.0.0.1
    # WebSocket port (the Foxglove app's default); 0 = any free port, given in the start line
    port: 8765
    # topics served from the start (absolute names); a topic is subscribed only while a
    # client is subscribed to its channel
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
      - /parameter_events
      - /pmsm/sim_plant/applied_load
      - /pmsm/daq_bridge/applied_voltage
      - /pmsm/acs_tuner/progress
    # also serve every other /pmsm topic once it appears on the graph
    serve_all_pmsm: true
    # graph poll for new topics [s]
    discovery_period: 0.5
    # source of the channel ~/gains (effective gains, fuzzy multipliers)
    controller_state: /pmsm/fstpid_controller/state
    # source of the channel ~/acs_progress (cost per ACS iteration)
    tuner_progress: /pmsm/acs_tuner/progress
    # most messages a second each channel sends (a 1 kHz topic: its newest sample every
    # 1/max_rate_hz s; slower topics come through whole); the recorder keeps every message
    max_rate_hz: 100.0
    # events: EventsExecutor (the cheapest); single: SingleThreadedExecutor
    executor: events
