# Paper Scenario 6: flexibility + clearance (S2 + S3), no preload.
scenario:
  name: S6
  description: flexibility + clearance (S2 + S3), no preload
effects:
  flexibility: {}
  clearance: {}
