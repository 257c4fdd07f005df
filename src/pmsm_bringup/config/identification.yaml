# identification (pmsm_identification): chirp experiment, NLS fit, validation, model out.
# See doc/identification.md for every parameter.
/**/identification:
  ros__parameters:
    # drive values (rate_hz, limits, speed_per_volt) come from the drive profile; so does
    # chirp.f1 (min(60 Hz, 0.25 rate_hz): a chirp end above 0.4 rate_hz is refused)
    controller_node: fstpid_controller   # its `mode` is set off during the experiments
    tuner_node: acs_tuner                # receives model.num / model.den [rad/s per V]
    plant_node: sim_plant
    reset_plant: false                   # call <plant_node>/reset first, when present
    model_path: ''                       # written atomically after a successful run; '' =
                                         # <ROS home>/pmsm/identification/pmsm_model.yaml
    figure_dir: ''                       # '' = <model_path dir>/identification_figures
    figures: true
    # chirp of eq. (1): u = offset + amplitude sin(phi0 + 2 pi f0 (k^t - 1)/ln k), 0.5..4.5 V
    chirp.f0: 0.2                        # Hz
    chirp.duration: 8.0                  # s
    chirp.amplitude: 2.0                 # V
    chirp.offset: 2.5                    # V
    chirp.phi0: 0.0                      # rad
    # validation experiments (Fig. 6)
    validation.signals: [step, square, sine]
    validation.duration: 2.0             # s each
    step.initial: 0.0
    step.final: 2.0
    step.t_step: 0.05
    square.low: 1.0
    square.high: 3.0
    square.frequency: 2.0
    sine.offset: 2.5
    sine.amplitude: 1.5
    sine.frequency: 5.0
    settle_time: 1.0                     # s of sample time holding each input's first value
    # safety
    max_speed: 314.1592653589793         # rad/s (10 V of speed signal)
    dac_min: 0.0
    dac_max: 5.0
    sample_timeout: 2.0                  # s without a speed sample -> abort
    service_timeout: 5.0                 # s to wait for the controller / tuner
    # fitting
    structures: [p1, p2, p2z1, p3]
    max_delay: 5                         # samples: input delays 0..max_delay searched (0: none)
    parsimony_tol: 0.5                   # fit points a larger structure must gain
    min_samples: 200
    min_input_span: 0.05                 # V
    executor: events                     # of the loop node: events | single
