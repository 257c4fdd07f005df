# acs_tuner (pmsm_acs_tuner): ACS tuning of the controller gains on the identified model.
# Units SI / topic units: model in rad/s per V, gains V s/rad, V/rad, V s^2/rad. See doc/tuner.md.
/**/acs_tuner:
  ros__parameters:
    # drive values (rate, limits, speed_per_volt) come from the drive profile
    # identified model (set by the identification node); [0.0] = no model yet
    model.num: [0.0]
    model.den: [0.0]
    model.delay: -1.0                    # its input delay [s] (< 0: none; loop.io_delay applies)
    model.ts: 0.0                        # its sample period [s] (0: none)
    # its measured frequency response, trusted band [rad/s] and error bound ([0.0]: none)
    model.frf.w: [0.0]
    model.frf.re: [0.0]
    model.frf.im: [0.0]
    model.frf.coherence: [0.0]
    model.band: [0.0]
    model.error_bound: [0.0]
    controller_node: fstpid_controller   # its kp, ki, kd (ke, kde) are set atomically
    controller_timeout: 5.0              # s to wait for its parameter service
    loop.from_controller: true           # score on the controller's law settings (false: loop.*)
    # verification on the plant after a tune (pmsm_acs_tuner.verify): a small step with the
    # new gains, judged against the model's prediction; back off, or roll back
    verify.enabled: true
    verify.step_fraction: 0.1            # of the speed range g (u_max - u_min)
    verify.reference: -1.0               # operating point [rad/s]; < 0: loop.reference
    verify.settle: 0.3                   # s, least hold before the step
    verify.window: 0.0                   # s per window; 0: 5 x the predicted settling
    verify.band: 0.25                    # distance allowed from the prediction, of the step
    verify.max_saturated: 0.05           # share of commands at a limit
    verify.decay: 0.5                    # error envelope, last third / first third
    verify.backoff: [0.5, 0.25]          # fractions of the change tried after a failure
    verify.operating_step: true          # then the step to rest and back (the current limit)
    verify.max_overshoot: 15.0           # % of that step, at most
    verify.reidentify: false             # learn from a failed step: refit, retune, verify
    verify.rounds: 2                     # rounds of verify.reidentify
    verify.plant_node: sim_plant         # a paused simulated plant is resumed for the step
    verify.max_speed: 314.1592653589793  # rad/s: beyond it the step stops
    verify.timeout: 60.0                 # s of wall time per step
    target: pid                          # a controller type: pid (kp, ki, kd); fstpid (also ke, kde)
    loop.horizon: 1.0                      # simulated step horizon [s]
    loop.reference: 62.83185307179586      # reference step [rad/s] (20 pi = 2 V of speed signal)
    loop.d_filter_tau: 0.002               # derivative filter time constant of the law [s]
    loop.tracking_tau: 0.02                # back-calculation tracking time constant [s] (0: from the gains)
    loop.anti_windup: back_calculation     # back_calculation | conditional_integration | none
    loop.derivative_on: measurement        # measurement | error
    loop.ke: 0.015915494309189534          # fuzzy error normalizing gain when not tuned [s/rad]
    loop.kde: 0.001                        # fuzzy error-rate normalizing gain when not tuned [s^2/rad]
    loop.setpoint_weight: 1.0              # setpoint weight b of the proportional term
    loop.d_setpoint_weight: 0.0            # setpoint weight c of the derivative (on the measurement)
    loop.tune_setpoint_weight: auto        # b tuned with the gains: auto (where the load is at the command) | 'true' | 'false'
    loop.i_deadband: 0.0                   # integration dead-band of the law [rad/s]
    loop.i_min: -5.0                       # integral-term clamp, low [V] (-.inf: none)
    loop.i_max: 5.0                        # integral-term clamp, high [V] (.inf: none)
    loop.load_time: -1.0                   # load torque step instant [s] (< 0: none)
    loop.load_torque: 0.0                  # load torque after the step [N m]
    # load torque referred to the drive input [V/(N m)] (the drive profile's derived load gain)
    loop.volts_per_newton_metre: 0.7072814719799344
    loop.band: 0.02                        # settling band, fraction of the step
    cost.kind: j1                          # j1 | iae | ise | itae
    cost.c1: 10.0                          # J1 weight of the rise time [1/s]
    cost.c2: 0.1                           # J1 weight of the overshoot [1/%]
    cost.c3: 10.0                          # J1 weight of the settling time [1/s]
    cost.c4: 1.0                           # J1 weight of the steady-state error [1/%]
    cost.t_rd: 0.01                        # desired rise time [s]
    cost.m_pd: 1.0                         # desired overshoot [%]
    cost.t_sd: 0.03                        # desired settling time [s]
    cost.e_ssd: 0.1                        # desired steady-state error [% of the step]
    cost.c7: 10.0                          # weight of the delay time (to half the step) [1/s]
    cost.t_dd: 0.01                        # desired delay time [s]
    cost.c_tie: 1.0                        # weight of the normalized IAE tie-break [1/s]
    cost.worst: 1000000.0                  # cost of an unstable or unsettled candidate
    cost.hold: 0.1                         # fraction of the horizon the response must end inside the band
    cost.c5: 0.1                           # weight of the peak deviation after a load step [1/%]
    cost.d_pd: 1.0                         # desired peak deviation after a load step [% of the reference]
    cost.c6: 10.0                          # weight of the recovery time after a load step [1/s]
    cost.t_recd: 0.03                      # desired recovery time after a load step [s]
    cost.min_gain_margin_db: 6.0           # required gain margin at the loop rate and delay [dB] (0: none)
    cost.min_phase_margin_deg: 45.0        # required phase margin [deg] (0: none)
    cost.min_modulus_margin: 0.5           # required modulus margin min |1 + L| (0: none)
    cost.crossover_room: 1.0               # with a measurement: crossover below band top / this
    scenarios.set: paper                   # paper (Tests 1-3) | paper_full | a YAML file | none (loop.*)
    scenarios.combine: sum                 # sum (weighted mean) | worst (largest weighted cost)
    scenarios.held_out: default            # scored after the tune: default | none | a YAML file
    seed.from_pid: true                    # fuzzy target: start from the best PID of the same settings
    acs.ants: 20                           # colony size
    acs.iterations: 0                      # iterations (0: from acs.evaluations_per_gain)
    acs.q0: 0.5                            # exploitation probability
    acs.beta: 2.0                          # heuristic weight
    acs.rho: 0.5                           # local evaporation
    acs.alpha: 0.1                         # global evaporation
    acs.tau0: 0.0                          # initial pheromone (0: automatic)
    acs.heuristic: best                    # best | uniform
    acs.patience: 0                        # early stop after this many iterations without improvement (0: off)
    acs.tol: 1.0e-09                       # relative improvement that counts
    acs.seed: 0                            # random seed (deterministic for a seed)
    acs.archive: 60                        # best tours kept for the local search (0: graph ants only)
    acs.local: 0.9                         # fraction of the ants sampled around the archive
    acs.q: 0.1                             # locality of the archive sampling
    acs.xi: 0.7                            # width of the archive sampling
    acs.restart: 8                         # restart after this many iterations without improvement (0: never)
    acs.evaluations_per_gain: 333          # budget per searched gain when acs.iterations is 0
    encoding.digits: 5                     # digits (graph lines) per gain
    encoding.points: [0]                   # digits before the decimal point per gain ([0]: the target default)
    encoding.scales: [0.0]                 # scale per gain ([0.0]: 1 for every gain)
    executor: multi                        # the tune waits in its callback: needs threads
