# identification (pmsm_identification): chirp experiment, NLS fit, validation, model out.
# See doc/identification.md for every parameter.
/**/identification:
  ros__parameters:
    # decimated twins <topic>/view of the loop topics for the live view [Hz] (published
    # only while the view reads them; 0: none, the view then reads the topics)
    view_rate_hz: 100.0
    # drive values (rate_hz, limits, speed_per_volt) come from the drive profile; so does
    # chirp.f1 (min(60 Hz, 0.25 rate_hz): a chirp end above 0.4 rate_hz is refused)
    controller_node: fstpid_controller   # its `mode` is set off during the experiments
    tuner_node: acs_tuner                # receives the model.* parameters: model, delay,
                                         # measured frequency response, band, error bound
    plant_node: sim_plant
    reset_plant: false                   # call <plant_node>/reset first, when present
    model_path: ''                       # written atomically after a successful run; '' =
                                         # <ROS home>/pmsm/identification/pmsm_model.yaml
    figure_dir: ''                       # '' = <model_path dir>/identification_figures
    figures: true
    # chirp of eq. (1): u = offset + amplitude sin(phi0 + 2 pi f0 (k^t - 1)/ln k), 2..3 V: small
    # enough for the drive to stay off its current limit (a linear model of a saturated drive
    # is wrong where the loop crosses over)
    chirp.f0: 0.2                        # Hz
    chirp.duration: 8.0                  # s
    chirp.amplitude: 0.5                 # V
    chirp.offset: 2.5                    # V
    chirp.phi0: 0.0                      # rad
    chirp.tail: 0.3                      # s at the first value after the sweep (part of it)
    # the drive's torque (effort of the speed samples, where measured) against its limit
    chirp.adapt: true                    # halve the amplitude while the drive sits at it
    chirp.max_limited_percent: 1.0       # % of the chirp allowed at the limit
    chirp.min_amplitude: 0.1             # V
    torque_limit: 0.0                    # N m; 0: the record's largest |torque| (flat tops)
    # the measured frequency response (H1) and the choice of structure against it
    frf.points: 120
    frf.bandwidth: 0.08                  # relative half-width of the frequency averaging
    frf.min_coherence: 0.9               # of a trusted point
    frf.max_error: 0.3                   # |P_model / H - 1| inside the trusted band
    frf.phase_tol: 5.0                   # deg RMS around the crossover
    frf.gain_tol: 1.5                    # dB RMS around the crossover
    fractional_delay: true               # also fit each structure's delay continuously
    # validation experiments (Fig. 6), small signals about the operating point
    validation.signals: [step, square, sine]
    validation.duration: 2.0             # s each
    step.initial: 2.0
    step.final: 2.5
    step.t_step: 0.05
    square.low: 2.25
    square.high: 2.75
    square.frequency: 2.0
    sine.offset: 2.5
    sine.amplitude: 0.375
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
