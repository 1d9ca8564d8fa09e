"""Flat layouts of controller state, gains and design model, shared by the compiled laws.

Each controller instance (one cylinder) owns a float64 state vector of N_STATE entries and a
gains vector; this module is the only place that knows their indices.
"""

# --- kinds ----------------------------------------------------------------------------------
PID, SMC, ASMC, ADRC, ARC = 0, 1, 2, 3, 4
KINDS = {"pid": PID, "smc": SMC, "asmc": ASMC, "adrc": ADRC, "arc": ARC}

# --- state vector -----------------------------------------------------------------------------
(S_FAULT, S_FAULT_CODE, S_LAST_X, S_LAST_P1, S_LAST_P2, S_STALE, S_SURFACE, S_DHAT, S_NODES,
 S_INTEG, S_DFILT, S_XPREV, S_STARTED, S_U, S_TRACK_COUNT, S_TRACK_REF, S_TRACK_PHASE,
 S_P1_FILT, S_P2_FILT, S_LAST_U, S_XHAT, S_FORCE_FILT, S_VR_PREV, S_PL_LOW) = range(24)
# S_P*_FILT: filtered pressures [Pa]
# S_LAST_U: the guard's previous command [V] (0 V after a fault), for the stale watchdog
# S_XHAT: the ADRC observer's position estimate z1 [m]; its total disturbance [m/s] is S_DHAT
# and its previous spool opening [-] S_U, as the ASMC's estimate and desired opening
# ARC: S_FORCE_FILT the filtered desired force [N], S_VR_PREV the previous reference velocity
# [m/s], S_INTEG the load estimate [N], S_DFILT the rod velocity estimate [m/s]
# ASMC with composite adaptation: S_DFILT the filtered measured rod speed, S_MODEL_FILT the
# design model's speed under the held command, filtered alike [m/s]
S_MODEL_FILT = S_FORCE_FILT
# S_PL_LOW: the low-passed load pressure p1 - n p2 [Pa] of the active damping (kernel)
RBF_MAX_NODES = 40
RBF_DIM = 3                                    # network input: error, reference velocity, load p
S_CENTRES = S_PL_LOW + 1                            # RBF_MAX_NODES x RBF_DIM centres
S_WEIGHTS = S_CENTRES + RBF_MAX_NODES * RBF_DIM
N_STATE = S_WEIGHTS + RBF_MAX_NODES

# fault codes (diagnostics)
FAULT_NONE, FAULT_NONFINITE, FAULT_RANGE, FAULT_STALE, FAULT_REFERENCE, FAULT_TRACKING = range(6)
FAULT_NAMES = {FAULT_NONE: "none", FAULT_NONFINITE: "non-finite measurement",
               FAULT_RANGE: "measurement out of range", FAULT_STALE: "stale measurement",
               FAULT_REFERENCE: "reference out of range",
               FAULT_TRACKING: "tracking error not decreasing"}

# --- gains vector: safety block, then the law's own gains (SI units) ---------------------------
G_WATCHDOG, G_X_MARGIN, G_P_MAX, G_TRACK_LIMIT, G_TRACK_SAMPLES = range(5)   # -, m, Pa, m, -
G0 = 5
# PID
G_KP, G_KI, G_KD, G_TF, G_KFF = G0, G0 + 1, G0 + 2, G0 + 3, G0 + 4
# SMC and ASMC share the surface and the linear terms
G_K1, G_K2, G_K3, G_EPS, G_PHI = G0, G0 + 1, G0 + 2, G0 + 3, G0 + 4
# ASMC only
(G_ALPHA, G_BETA, G_DZ_WIDTH, G_GAMMA, G_SIGMA, G_E_SCALE, G_V_SCALE, G_WIDTH, G_ADD_DIST,
 G_ADD_SURFACE, G_MERGE_DIST, G_CENTRE_RATE, G_MAX_NODES, G_USE_DZ, G_USE_RBF) = range(G0 + 5,
                                                                                      G0 + 20)
G_P_FILTER = G0 + 20     # SMC and ASMC: time constant of the design model's pressure filter [s]
# ADRC: controller and observer bandwidths [rad/s]; the dead-zone inverse and the pressure
# filter in the ASMC's slots
G_OMEGA_C, G_OMEGA_O = G0, G0 + 1
# ARC: the backstepping gains in the surface's slots (k1, k2, k3 [1/s]), then the load
# adaptation rate [N/m], the desired-force filter and the velocity filter [s]; the dead-zone
# inverse in the ASMC's slots
G_GAMMA_LOAD, G_FORCE_FILTER, G_VELOCITY_FILTER = G0 + 3, G0 + 4, G0 + 5
# ASMC composite adaptation: prediction-error gain [1/s] and the speed filter [s]
G_PRED_GAIN, G_PRED_FILTER = G0 + 21, G0 + 22
# Every built-in law: active damping (dynamic pressure feedback, kernel) gain [V/Pa] and the
# time constant of its high-pass filter [s]
G_DAMP_GAIN, G_DAMP_FILTER = G0 + 23, G0 + 24
N_GAINS = G0 + 25

# --- design model vector (nominal parameters only) ----------------------------------------------
(DM_A1, DM_A2, DM_N, DM_M, DM_PS, DM_PT, DM_KFLOW, DM_KVR, DM_KVS, DM_UVR, DM_UVS, DM_ULIM,
 DM_CI, DM_L, DM_G_FLOOR, DM_MASS, DM_BULK, DM_V01, DM_V02, DM_VISCOUS) = range(20)
# DM_MASS: the mass a rod moves [kg] (the mean of the platform's two diagonal entries and a
# piston), DM_BULK: bulk modulus [Pa], DM_V01/DM_V02: dead volumes [m^3], DM_VISCOUS: viscous
# friction [N s/m] (ARC's load-pressure model)
N_DESIGN = 20
