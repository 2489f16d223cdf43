# Delta SIAX D3-1600 as simulated in the reference study (shared/reference, "the paper":
# MDPI 2023, CC BY 4.0). SI units throughout; every key name carries its unit.
# "paper T2" = Table 2, "paper T1" = Table 1, "facts" = shared/reference/paper-facts.md.
# CHOSEN = the paper does not give it; the reason follows.
robot:
  name: delta_siax_d3_1600
  gravity_m_s2: 9.81                 # standard gravity, along -Z of frame `base`
  base:
    l0_m: 0.125                      # paper T2 l0 = 125 mm, read as R - r (facts: matches the paper's kinematics)
    platform_radius_m: 0.075         # CHOSEN r: only R - r enters the kinematics of P; 75 mm is the size of a
                                     # small-payload Delta platform and sets the lever of the platform tilt under clearance
  crank:                             # element 1 (rigid)
    length_m: 0.500                  # paper T2 l1
    mass_kg: 1.58                    # paper T2 m1
    diameter_m: 0.062                # paper T2 d1 (tube; inertia computed as a slender rod of this mass)
  rod:                               # elements 2 and 3 of each arm (the parallelogram)
    length_m: 1.106                  # paper T2 l2 = l3
    mass_kg: 2.677                   # paper Fig. 9: the mass of the rod body the paper simulated (a solid steel
                                     # 20 mm x 1.106 m rod has 2.73 kg). Table 2 says 0.34 kg; the paper's S1 and S2
                                     # results are reproduced with 2.677 kg (ratios 0.8-1.4), not with 0.34 kg (0.04-0.7):
                                     # see README. Table 2's value: --model config/variants/table2_rods.yaml
    diameter_m: 0.020                # paper T2 d2 = d3; solid section for the bending stiffness
    spacing_m: 0.106                 # CHOSEN: distance between the two rods of a parallelogram, read from paper T2 a1 = 106 mm
  platform:                          # element 4 (rigid); P is its characteristic point
    mass_kg: 2.0                     # CHOSEN: not given; 2 kg with the 5 kg payload gives the 7 kg used by the facts' torque check
    tool_point_offset_m: 0.0         # CHOSEN: P at the platform centre (facts: gives 8.33 m/s; 0.19 m below would give |r_P| 1.245 m)
  payload:                           # element 5: cylinder under the end effector
    mass_kg: 5.0                     # paper T1 / section 2
    radius_m: 0.05                   # CHOSEN: a steel cylinder of 5 kg, 50 mm radius, 80 mm high (rho about 7960 kg/m^3)
    height_m: 0.08
  motor:
    rotor_inertia_kg_m2: 0.0         # CHOSEN: the paper's model is "without motors" (section 2); motion is prescribed
  material:                          # "all bodies are made of steel" (paper section 2); usual values (facts)
    youngs_modulus_Pa: 2.10e11
    density_kg_m3: 7850.0
    poisson_ratio: 0.3
plugins: []                          # user effect modules (dotted names or .py files), see docs/effects.md
trajectory:                          # reference motion (paper section 2, Fig. 3)
  duration_s: 0.2                    # paper: T = 0.2 s
  start_deg: [0.0, 0.0, 0.0]         # paper: all cranks horizontal at the start
  displacement_deg: [70.0, 41.0, -36.0]   # paper: +70 (A), +41 (B), -36 (C)
simulation:
  output_rate_hz: 10000.0            # CHOSEN: 0.1 ms samples, so that clearance impacts (about 0.1 ms) are resolved
  rtol: 1.0e-7                       # CHOSEN: error-controlled integration (scipy); halving is tested for convergence
  atol: 1.0e-9
  max_step_s: 1.0e-3                 # CHOSEN: never step over a 1 ms feature of the command
  settle_s: 0.0                      # time held at the start pose before the motion [s]
  method: RK45                       # CHOSEN: scipy solve_ivp method (explicit, error-controlled) of the dynamic analysis
  analysis: auto                     # CHOSEN: kinematic where the model is rigid with ideal joints (the motors' motion
                                     # fixes every body: solved at each stamp, no integration, plant/kinematic.py),
                                     # else dynamic (integrated with `method`); `dynamic` forces the reference solution
  evaluation_budget_per_s: 5.0e6     # CHOSEN: a run that needs more evaluations of the equations of motion per simulated
                                     # second is crawling (diverging); the stiffest scenario, S7_preload, needs 1e6
  baumgarte_rad_s: 200.0             # CHOSEN: loop-closure drift correction, critically damped at 200 rad/s
                                     # (far below the error-controlled step rate, far above the motion's 5 Hz)
