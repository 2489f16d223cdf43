# Parameters of the built-in effects, used when a scenario switches an effect on without
# giving them. SI units; "paper" = shared/reference/delta-study-paper.txt, "notes" =
# shared/reference/modelling-notes.md. CHOSEN = not given by the paper; the reason follows.
effects:
  friction:                                # delta_twin/effects/friction.py
    mu_static: 0.11                        # paper section 3 (S1): steel on steel with lard oil, static
    mu_dynamic: 0.084                      # paper: dynamic
    ball_radius_m: 0.001                   # CHOSEN: the paper gives none; ADAMS' default BALL_RADIUS is 1 model
                                           # length unit = 1 mm in a mm model (notes), which the paper most likely kept
    stribeck_velocity_rad_s: 0.1           # CHOSEN: ADAMS' default stiction transition velocity 0.1 mm/s on a 1 mm ball
    regularisation_velocity_rad_s: 0.01    # CHOSEN: a tenth of the Stribeck velocity, so that the smooth sign
                                           # function does not reshape the Stribeck curve; joint rates reach ~10 rad/s
  clearance:                               # delta_twin/effects/clearance.py
    clearance_m: 1.0e-4                    # paper section 3.3 (S3): 0.1 mm in all 12 spherical joints
    contact_law: hertz                     # CHOSEN: steel Hertz contact (notes); adams_impact = ADAMS' IMPACT defaults
    contact_ball_radius_m: 0.010           # CHOSEN: a ball as wide as the 20 mm rod (paper T2 d2); gives K = 1.5e11 N/m^1.5 (notes)
    restitution: 0.9                       # notes: usual for lubricated steel
    reference_impact_velocity_m_s: 0.1     # CHOSEN: order of the speed at which a ball crosses a 0.2 mm gap in ~1 ms
    preload_N: 0.0                         # paper: no preload mentioned; the *_preload scenarios use 1000 N (see them)
    impact_stiffness_N_m_e: 3.98e11        # ADAMS IMPACT default k = 1e5 N/mm^2.2, in SI: 1e5 * 1000^2.2 (adams_impact only)
    impact_exponent: 2.2                   # ADAMS IMPACT default e (adams_impact only)
    impact_damping_N_s_m: 1.0e4            # ADAMS IMPACT default c_max = 10 N s/mm (adams_impact only)
    impact_penetration_m: 1.0e-4           # ADAMS IMPACT default d = 0.1 mm (adams_impact only)
  flexibility:                             # delta_twin/effects/flexibility.py (rods 2 and 3 elastic, paper S2)
    segments: 4                            # CHOSEN: the smallest number of RFE spring elements whose first two
                                           # free-free bending pairs lie within 2 % of Euler-Bernoulli (n = 4: -0.07 %,
                                           # -0.23 %; n = 3: +0.2 %, +11.8 %); the paper kept two pairs (< 250 Hz)
    compliance_scale: 1.0                  # CHOSEN: the rods as specified: bending stiffness E I / l from E and d
                                           # (Euler-Bernoulli); k scales by 1 / compliance_scale (diagnose fits it)
    axial_compliance_scale: 0.0            # CHOSEN: axially rigid rods by default (no axial coordinates), so that S2
                                           # and every result built on it stay as they were (the paper's RFE rods do
                                           # not stretch either); 1 = the stated steel rods stretch, E A / (c_a l) per
                                           # element, 30 um under S2's 1.8 kN (effects/flexibility.py). The linearised
                                           # path does not model it: a run with c_a > 0 is integrated
    axial_segments: 0                      # CHOSEN: a stretching spring at every bending joint (as the rods were built
                                           # until 2026-12-24); n_a < segments puts n_a of them at the joints nearest
                                           # the classic layout: 8 segments with 2 follow an independent engine's
                                           # beams as closely as with 8, at a seventh of an integrated run's cost
    damping_ratio: 0.01                    # notes: ADAMS' default modal damping, 1 % below 100 Hz, which the paper's
                                           # 78.7 Hz first rod mode got; applied to the rod's first free-free mode,
                                           # stiffness-proportional (d = beta k), so higher modes get more
    start_in_static_equilibrium: 1         # CHOSEN: start in the static sag under gravity (as the rigid reference
                                           # starts in equilibrium), so that S2 shows what the motion excites
  # candidates an engineer suspects next (used by diagnose; zero by default: the nominal robot has none)
  payload_mass:                            # delta_twin/effects/payload_mass.py
    mass_error_kg: 0.0
  motor_viscous_friction:                  # delta_twin/effects/motor_viscous_friction.py
    viscous_N_m_s: 0.0
  motor_coulomb_friction:                  # delta_twin/effects/motor_coulomb_friction.py
    coulomb_N_m: 0.0
    regularisation_velocity_rad_s: 0.05    # CHOSEN: 1 % of the motors' peak 5.7 rad/s (C), far below it
  encoder_offset:                          # delta_twin/effects/encoder_offset.py (acts on the measured angles only)
    offset_a_rad: 0.0                      # CHOSEN: 0, the nominal robot's encoders read true; a homing or mounting
    offset_b_rad: 0.0                      # error shows as a constant measured-minus-commanded angle (diagnose
    offset_c_rad: 0.0                      # fits it); 19-bit encoders resolve 1.2e-5 rad
  encoder_gain:                            # delta_twin/effects/encoder_gain.py (acts on the measured angles only)
    gain_a: 0.0                            # CHOSEN: 0, the nominal robot's encoders read true; a wrong resolution
    gain_b: 0.0                            # or gear-ratio setting shows as a measured-minus-commanded angle that
    gain_c: 0.0                            # grows with the angle (diagnose fits it) [-: measured / true - 1]
