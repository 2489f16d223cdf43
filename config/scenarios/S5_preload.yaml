# Paper Scenario 5 with preloaded rod pairs: friction + clearance, each parallelogram's rods pressed together
# by springs of 1000 N at both ends. CHOSEN: with the 2.677 kg rods, 1000 N keeps every ball on its
# socket wall over the whole motion (smallest joint force 670 N), while 300 N, the figure at which an
# independent engine with lighter rods saw no separation (shared/reference/modelling-notes.md), still
# lets balls leave their walls. Real Delta robots preload their rod pairs with springs for this
# reason. The paper mentions no preload.
scenario:
  name: S5_preload
  description: friction + clearance, rod pairs preloaded with 1000 N springs
effects:
  friction: {}
  clearance: {preload_N: 1000.0}
