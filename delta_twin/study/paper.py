"""The reference study's published numbers (shared/reference/paper-facts.md), for side-by-side tables.

Each value is what the paper prints (section and figure in the comment); None where the paper
gives only a qualitative statement.
"""

REFERENCE = {
    "v_P_max": 8.0,          # m/s, section 2, Fig. 5b
    "t_v_P_max": 0.1,        # s, Fig. 5b
    "a_P_max": 120.0,        # m/s^2, Fig. 5c (at about 0.052 s and 0.158 s)
    "r_P_final": 1.245,      # m, Fig. 5a
    "torque_max": {"TA": 750.0, "TB": None, "TC": None},   # N m, "< 750 N m", T_A largest (Fig. 6)
    "joint_peaks": {
        "velocity_deg_s": [656.0, 384.0, 292.0],           # Fig. 3b
        "acceleration_deg_s2": [10103.0, 5124.0, 4500.0],  # Fig. 3c
    },
}

# maximum absolute deviation from the ideal model, SI units (section 3, Figs. 7-21)
SCENARIOS = {
    "S1": {"r_P": 0.0, "v_P": 0.0, "a_P": 0.0, "TA": 0.508, "TB": 0.207, "TC": 0.241},
    "S2": {"r_P": 4.2e-6, "v_P": 3.1e-4, "a_P": 5.0, "TA": 26.4, "TB": 10.8, "TC": 25.3},
    "S3": {"r_P": 1.18e-4, "v_P": 3.5e-3, "a_P": 0.068, "TA": 1.7, "TB": 0.49, "TC": 0.47},
    "S4": {"r_P": 4.23e-6, "v_P": 4.2e-4, "a_P": 6.0, "TA": None, "TB": None, "TC": None},
    "S5": {"r_P": 1.18e-4, "v_P": None, "a_P": None, "TA": 2.12, "TB": 0.36, "TC": 1.11},
    "S6": {"r_P": 4.2e-6, "v_P": None, "a_P": None, "TA": 50.0, "TB": 30.0, "TC": 20.0},
    "S7": {"r_P": None, "v_P": None, "a_P": None, "TA": 120.0, "TB": 80.0, "TC": 70.0},
}
# the paper's additive figures (sum of single-effect deviations) where printed
ADDITIVE = {
    "S6": {"TA": 20.0, "TB": 10.0, "TC": 22.0},
    "S7": {"TA": 20.0, "TB": 10.0, "TC": 10.0},
}
START_OFFSET_S3_M = 2.0e-4   # section 3.3: "deviation of the characteristic point in the initial position is 0.2 mm"
