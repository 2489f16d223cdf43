# Paper Scenario 6 with preloaded rod pairs: flexibility + clearance, each parallelogram's rods pressed together
# by springs of 300 N at both ends. CHOSEN: 300 N is the preload at which an independent engine
# found every ball staying on its socket wall (shared/reference/modelling-notes.md); real Delta
# robots preload their rod pairs with springs for this reason. The paper mentions no preload.
scenario:
  name: S6_preload
  description: flexibility + clearance, rod pairs preloaded with 300 N springs
effects:
  flexibility: {}
  clearance: {preload_N: 300.0}
