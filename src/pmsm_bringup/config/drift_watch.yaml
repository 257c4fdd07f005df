# drift_watch (pmsm_acs_tuner): is the model still the drive? The residual of the model against
# the running loop, a CUSUM on it, re-identification from the loop, a proposed or verified
# retune. See doc/drift.md. Drive values (rate) come from the drive profile.
/**/drift_watch:
  ros__parameters:
    model_source: tuner                  # tuner (its model.*) | identification | parameters
    model.num: [0.0]                     # model_source parameters: the model [rad/s per V]
    model.den: [0.0]
    model.delay: 0.0                     # s
    tuner_node: acs_tuner
    controller_node: fstpid_controller   # set to mode off on a fault (0 V by the plant's watchdog)
    identification_topic: identification/result
    command_topic: voltage_command       # or sim_plant/applied_voltage: what the drive got
    watch.block: 20                      # samples per CUSUM block
    watch.settle: 1.0                    # s the predictor runs before the calibration
    watch.calibrate: 4.0                 # s of noise and block statistics at the start
    watch.arl_s: 1.0e+7                  # s, average run length to a false alarm
    watch.shift: 3.0                     # standard deviations the CUSUM is tuned for
    watch.offset_tau: 2.0                # s, the residual's slow offset
    reid.window: 2.0                     # s of the loop after an alarm refitted from
    reid.burn: 0.3                       # s of it not scored
    reid.min_excitation: 0.02            # V, command std below which the window is too poor
    retune: propose                      # off | propose | apply (~/tune verified)
    retune.min_phase_margin_deg: 55.0    # the tuner's phase margin for a retune (0: its own)
    tune_timeout: 300.0
    service_timeout: 5.0
    fault.torque_limit: 0.0              # N m; 0: not checked (the physical model: 8.63)
    fault.limit_time: 0.2
    fault.stall_speed: 1.0               # rad/s
    fault.stall_command: 0.5             # V
    fault.stall_time: 0.5
    executor: events                     # events | single
