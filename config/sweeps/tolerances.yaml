# A tolerance sweep of the rigid robot with spherical-joint friction (the paper's S1):
#   delta-twin sweep config/sweeps/tolerances.yaml --out results/tolerances
# How far do the tool point P and the driving torques stray from the nominal S1 robot when the
# joints' friction, the payload and the rods' length vary within their tolerances?
name: tolerances
model:
  scenario: S1                       # the paper's S1: friction in the 12 spherical joints
  overlay:
    simulation:
      output_rate_hz: 1000.0         # CHOSEN: 1 ms samples; rigid runs have no feature shorter than the motion's 5 Hz
reference: base                      # deviations against S1 with every parameter at its nominal value
parameters:
  effects.friction.mu_dynamic:       # "friction anywhere in 0.05-0.12" (issue 12; nominal 0.084, paper S1), CHOSEN:
    distribution: uniform            # up to 0.11 only, the static coefficient (paper S1): the friction effect refuses
    low: 0.05                        # mu_dynamic > mu_static, so above 0.11 every run would be a failed run
    high: 0.11
  robot.payload.mass_kg:             # CHOSEN: 5 kg +- 2 % (1 sigma), a payload weighed on a shop scale
    distribution: normal
    mean: 5.0
    std: 0.1
  robot.rod.length_m:                # CHOSEN: 1.106 m +- 0.5 mm, a rod cut and ground to a usual length tolerance
    distribution: uniform
    low: 1.1055
    high: 1.1065
design: latin_hypercube
n: 200
seed: 2026
outputs: [max_abs_deviation, max_abs_vector_deviation, torque_max]
