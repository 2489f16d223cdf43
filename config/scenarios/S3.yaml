# Paper Scenario 3: clearance of 0.1 mm in the 12 passive spherical joints, no preload.
scenario:
  name: S3
  description: clearance in the spherical joints (no preload)
effects:
  clearance: {}
