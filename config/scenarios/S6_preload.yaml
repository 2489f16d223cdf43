# Paper Scenario 6 with preloaded rod pairs: flexibility + clearance, each parallelogram's rods pressed together
# by springs of 1000 N at both ends. CHOSEN: with the 2.677 kg rods, 1000 N keeps every ball on its
# socket wall over the whole motion (smallest joint force 670 N), while 300 N, the figure at which an
# independent engine with lighter rods saw no separation (shared/reference/modelling-notes.md), still
# lets balls leave their walls. Real Delta robots preload their rod pairs with springs for this
# reason. The paper mentions no preload.
scenario:
  name: S6_preload
  description: flexibility + clearance, rod pairs preloaded with 1000 N springs
effects:
  flexibility: {}
  clearance: {preload_N: 1000.0}
simulation:
  # CHOSEN: held on their walls, the balls never impact, so the run is smooth and the integrator's step is
  # held by stability (the platform rocking on its steel contacts near 13 kHz), not by accuracy: at rtol 1e-4
  # every maximum of S3/S5/S6/S7_preload stays within 2e-5 of its value at robot.yaml's 1e-7 (torque maxima
  # within 1e-6 relative, a_P's within 1.2e-5, P within 5e-10 m; measured 2026-12-20), in 2.3-3.9x less time.
  # tests/integration/test_clearance.py compares the two on S3_preload.
  rtol: 1.0e-4
  atol: 1.0e-7
