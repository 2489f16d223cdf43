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
