# Paper Scenario 5: friction + clearance (S1 + S3), no preload.
scenario:
  name: S5
  description: friction + clearance (S1 + S3), no preload
effects:
  friction: {}
  clearance: {}
