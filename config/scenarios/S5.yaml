# Paper Scenario 5: friction + clearance (S1 + S3), no preload.
scenario:
  name: S5
  description: friction + clearance (S1 + S3), no preload
effects:
  friction: {}
  clearance: {}
simulation:
  # CHOSEN: the balls rattle (impacts: chaotic), so a run is one realisation of the impacts and issue 8 judges
  # its statistics (r_P offset, torque-deviation RMS). Measured 2026-12-21 (compiled analysis, 5 realisations
  # each, rtol varied by 1-4 %): at rtol 1e-5 the mean r_P offset is within 0.2 % and the torque-deviation RMS
  # within 2.7 % (S3, S5) and 0.3 % (S6, S7) of the runs at robot.yaml's 1e-7, inside the realisations' own
  # spread at 1e-7 (standard deviation up to 4.4 %), in 2.3-2.8x fewer evaluations.
  # tests/integration/test_compiled_runs.py compares S3 at this tolerance with the reference path at 1e-7.
  rtol: 1.0e-5
  atol: 1.0e-7
