"""The per-step telemetry row: what one control step publishes.

The loop's compiled kernel writes rows of ``N_FIELDS`` float64 values in this
column order; ``engine.recording`` maps them onto MCAP channels.  Keep this the
one place that knows the order.
"""
FIELDS = (
    "t",           # time of step k, s
    "xg_dd",       # ground acceleration at step k, m/s^2 (0 without a substructure)
    "d",           # desired displacement for t_k, m
    "r",           # command sent at step k, held over [t_k, t_k+1), m
    "y",           # measured displacement at t_k, m
    "F",           # measured specimen force at t_k, N
    "tau_hat",     # a posteriori estimate of tau after step k, s (eq. 15)
    "k_hat",       # a posteriori estimate of k after step k
    "P_y",         # a posteriori covariance diagonal (eq. 16)
    "P_tau",
    "P_k",
    "innovation",  # z_k - h(x_k^-), m (eq. 15)
    "tau_true",    # the simulated plant's tau, s (NaN where unknown)
    "k_true",      # the simulated plant's k (NaN where unknown)
    "a_abs",       # absolute acceleration of the interface DOF, m/s^2 (substructure runs)
    "x_top",       # displacement of the last DOF relative to the ground, m (substructure runs)
    "lateness",    # realtime: start of step k after its release time, s (0 in fast mode)
    "rtt",         # network rig: round trip of the step's exchange, s (0 otherwise)
    "t_wall",      # wall-clock start of step k, monotonic s since the run's start
    "a0",          # ATS compensator: coefficients in force at step k (NaN for the other kinds)
    "a1",          # s
    "a2",          # s^2
    "guards",      # bit mask of step k's guards: engine.estimator's TAU_FLOOR 1, K_FLOOR 2, FROZEN 4,
                   # NO_EXCITATION 8, HELD 16; engine.loop's saturations GUARD_SATURATED 32 (r at the
                   # stroke), GUARD_RIG_SATURATED 64 (the rig's report), GUARD_VELOCITY 128
    "tau_c",       # the tau eq. (19) or the exact inverse used at step k (eadc: after compensator.max_adapt_rate), s; NaN: none
    "k_c",         # the k eq. (19) or the exact inverse used at step k; NaN: none
    "stability_margin",  # RTHS: the live stability margin in force at step k (engine.stability), written
                         # by the run's drain, not the loop; NaN before the first estimate or without an NS
    "target",         # OpenSees (substructure.kind = opensees): the target displacement the step's command
                      # r_k heads for, as OpenSees sent it, m; NaN while it is not known yet (realtime: the
                      # predictor extrapolates meanwhile) and in the safe state
    "analysis_step",  # ... the OpenSees analysis step the step belongs to (1, 2, ...; 0 before the first)
    "analysis_t",     # ... OpenSees' time sent with that step's target, s (NaN as the target)
)
N_FIELDS = len(FIELDS)
"""The row of a run with one actuator."""

# A run with two actuators (rig.kind = marths, engine.marths.run) has wider
# rows: the columns above hold actuator 1's d, r, y, F and estimates, and
# these follow them.  A one-actuator run's rows stop at N_FIELDS, so its
# ring, recording and stream are what they were.
ACTUATOR_2_FIELDS = (
    "d_2",         # actuator 2: desired stroke for t_k, m
    "r_2",         # ... command sent at step k, m
    "y_2",         # ... measured stroke at t_k, m
    "F_2",         # ... force at t_k, N
    "tau_hat_2",   # ... its lag's estimate after step k, s
    "k_hat_2",     # ... its gain's estimate (coupled: K_22), 1
)
DOF_FIELDS = (
    "X_target",      # the specimen's DOFs the numerical substructure asks for at t_k: translation, m
    "theta_target",  # ... rotation, rad
    "X",             # the DOFs imposed, from the measured strokes (the coupler's inverse): translation, m
    "theta",         # ... rotation, rad
)
WIDE_FIELDS = FIELDS + ACTUATOR_2_FIELDS + DOF_FIELDS
N_FIELDS_WIDE = len(WIDE_FIELDS)
"""The row of a run with two actuators."""
COL = {name: i for i, name in enumerate(WIDE_FIELDS)}
