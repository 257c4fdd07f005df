"""The run report: Markdown with PNG figures, written into the run folder (no rclpy).

:mod:`.analysis` reads the run folder and computes, :mod:`.figures` draws, :mod:`.markdown`
writes the text, one function per section (:data:`.markdown.SECTIONS`; sections 6 in
:mod:`.comparisons`, number formats in :mod:`.format`). The
controller variants and their labels come from :mod:`pmsm_bringup.experiments.variants`, made
from the controller registry.

A run folder (``runs/<UTC time>/``, made by ``pmsm demo``) holds::

    run.json                      what ran, with which settings, how long each phase took
    identify.json                 the identification node's answer (chosen model, fits)
    identification/model.yaml     every fitted candidate; identification/figures/*.png
    tune_pid.json                 the tuner's answer for the PID gains (ACS)
    tune_fstpid.json              the tuner's answer for FSTOPID (optional; tune_<type>.json)
    experiments/<name>/           bag/, trace.npz, result.json per experiment
                                  (<name> = test<N>_<variant>; the variants pid,
                                  fstpid, fstpid_acs: ..variants)

:func:`write_report` adds ``report.md`` and ``figures/``; the report links every bag of the run
(:func:`run_bags`: the folder and its ``.mcap`` file, relative to the report, the file Foxglove
and PlotJuggler open). The controller's settings are read
from what was recorded, never assumed: each experiment's bag holds the controller's parameters
(its ``/parameter_events``: gains, mode, ``rate_hz``, ``d_filter_tau``, ``u_min``, ``u_max``;
:func:`pmsm_bags.recorded_run.recorded_parameters`), and the loop analysis takes them from the
bag of the ACS-PID run. What it computes itself:

* the loop of the tuned PID as recorded, ``L(z) = C(z) P(z)`` at the recorded loop period
  ``Ts = 1 / rate_hz`` and the run's I/O delay (``run.json`` ``profile.io_delay_ms``,
  :func:`run_io_delay`), with ``P(z)`` the ZOH discretization of the identified model with
  that delay (:mod:`pmsm_acs_tuner.margins`) and
  ``C(z)`` the controller's discrete law as implemented in ``pmsm_controller.law`` (integral
  updated after the output, derivative through the first-order filter of the recorded time
  constant ``Tf = d_filter_tau``, backward Euler)::

      C(z) = Kp + Ki Ts / (z - 1) + Kd (a / Ts) (z - 1) / (z - (1 - a)),   a = Ts / (Tf + Ts)

  and its gain, phase and modulus margins and the closed-loop poles
  (:func:`pmsm_acs_tuner.margins.pid_loop_analysis`, the tuner's own check);
* the time-optimal settling bound of each test under the recorded output limits
  (:func:`pmsm_bringup.experiments.time_optimal.time_optimal_settling` on the identified
  model) and each controller's distance from it;
* the check of the paper's claim (:mod:`.claim`): per test, the tune's own cost J of each
  controller on the recorded test (the paper's five criteria with the tune's weights), Pareto
  dominance over the five criteria, and the paper's claim of that test on the criteria it
  names (Test 1's "removes the steady-state error faster" read as ``error_removal_time``, the
  time after which ``|e|`` stays below 1 % of the step, which no tune term weighs).
"""

from .analysis import (
    TABLE1,
    TABLE2,
    continuous_poles,
    error_removal_time,
    loop_analysis,
    measured_rate_hz,
    pid_tf,
    recorded_controllers,
    run_bags,
    run_io_delay,
    run_summary,
)
from .markdown import write_report

__all__ = ['TABLE1', 'TABLE2', 'pid_tf', 'loop_analysis', 'run_io_delay', 'continuous_poles',
           'recorded_controllers', 'run_bags', 'run_summary', 'write_report',
           'error_removal_time', 'measured_rate_hz']
