# The pmsm node graph: which nodes run (each in its own process), under which namespace, the
# parameters common to every node, and what "ready" means. Read by `pmsm launch`,
# `pmsm experiment` and `pmsm demo` (pmsm_bringup.graph.load_graph_config); the ROS 2 launch
# files (launch/sim.launch.py, launch/hardware.launch.py) start the same nodes with the same
# per-node files config/<node>.yaml.
graph:
  namespace: /pmsm
  # SIGINT -> (grace) -> SIGTERM -> 2 s -> SIGKILL when stopping [s]
  grace: 5.0
  # nodes and services must all be present within this time [s]
  ready_timeout: 40.0
  nodes:
    sim_plant:
      package: pmsm_daq_bridge
      executable: sim_plant
      config: sim_plant.yaml
      role: plant
      hardware: false
    daq_bridge:
      package: pmsm_daq_bridge
      executable: daq_bridge
      config: daq_bridge.yaml
      role: plant
      hardware: true
    fstpid_controller:
      package: pmsm_controller
      executable: fstpid_controller
      config: fstpid_controller.yaml
      role: controller
    identification:
      package: pmsm_identification
      executable: identification
      config: identification.yaml
      role: identification
    acs_tuner:
      package: pmsm_acs_tuner
      executable: acs_tuner
      config: acs_tuner.yaml
      role: tuner
  # none: every node its own process; loop: the plant and the controller as two nodes of one
  # process (graph.composed.loop), one loop thread driving the period and calling the
  # controller's law directly (pmsm_bringup.composed_loop_node, doc/realtime.md); the topics,
  # node names, parameters and services stay the same. `pmsm launch --compose` overrides it.
  compose: none
  composed:
    loop:
      name: pmsm_loop
      package: pmsm_bringup
      executable: pmsm_loop
      nodes: [sim_plant, fstpid_controller]
      # on the drive (pmsm launch --hardware --compose loop): the bridge's loop thread calls
      # the controller's law right after each read
      hardware:
        arguments: [--plant, daq_bridge]
        nodes: [daq_bridge, fstpid_controller]
  # started only on request (`pmsm launch --record DIR`, one per experiment in `pmsm experiment`)
  recorder:
    name: recorder
    package: pmsm_bags
    executable: recorder
    config: recorder.yaml
    role: recorder
    output_parameter: output
    # A lockstep loop runs flat out on both cores; a recorder that falls more than the
    # writers' 10-sample history behind loses messages. Its process gets the CPU first
    # (a negative nice needs CAP_SYS_NICE; without it the setting is dropped).
    nice: -5
  # the drift watch, started only on request (`pmsm launch --drift-watch`, the launch files'
  # drift_watch:=true): is the model still the drive (config/drift_watch.yaml, doc/drift.md)
  drift_watch:
    name: drift_watch
    package: pmsm_acs_tuner
    executable: drift_watch
    config: drift_watch.yaml
    role: watch
  # the live view, started only on request (`pmsm launch --view`, the launch files'
  # view:=true): a Foxglove WebSocket server on ws://127.0.0.1:8765 (config/view.yaml)
  view:
    name: view
    package: pmsm_bags
    executable: view
    config: view.yaml
    role: view
    # A client viewing every channel costs the view a good part of a core at 1 kHz (bench
    # view_cpu_percent, and the loop's latency beside it): it yields the CPU to the loop.
    nice: 10
  # every node gets these (a generated params file with the key /**, given first); drive
  # values (rate, model, speed_per_volt, limits) are the drive profile's, never set here
  common: {}
  # per-node parameters when the simulated plant runs in lockstep
  lockstep:
    sim_plant:
      clock: lockstep
    # The controller's stale watchdog runs on wall time; in lockstep a paused plant (between
    # the phases of an experiment) is not a fault, so the watchdog must not fire while the
    # plant waits. The plant's own hold_timeout still guards a lost answer. lockstep: a
    # hold's 0 V answers the samples, none is published on its own (at start-up, before the
    # plant's node name is known, it was taken for the answer to sample 0: every later
    # answer one sample late).
    fstpid_controller:
      stale_timeout: 60.0
      lockstep: true
  # per-node parameters on the real drive (hardware: the launch files' hardware.launch.py,
  # `pmsm launch --hardware`). The MOVIDRIVE runs in speed mode (its analog input is its
  # speed setpoint): its own PI speed loop takes a load torque up, so the tuner's model has
  # none of it at the command (pmsm_common.drive.LOAD_PATHS; doc/tuner.md)
  on_hardware:
    acs_tuner:
      loop.volts_per_newton_metre: 0.0
  # relative to the namespace; all must exist before the graph counts as ready
  services:
    - sim_plant/reset
    - fstpid_controller/reset
    - identification/identify
    - acs_tuner/tune
