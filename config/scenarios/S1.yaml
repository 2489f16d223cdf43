# Paper Scenario 1: friction in the 12 passive spherical joints (steel/steel, lubricated).
scenario:
  name: S1
  description: friction in the spherical joints
effects:
  friction: {}
