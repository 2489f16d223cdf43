# Paper Scenario 7: friction + flexibility + clearance (S1 + S2 + S3), no preload.
scenario:
  name: S7
  description: friction + flexibility + clearance (S1 + S2 + S3), no preload
effects:
  friction: {}
  flexibility: {}
  clearance: {}
