# Paper Scenario 4: friction + flexibility (S1 + S2).
scenario:
  name: S4
  description: friction + flexibility (S1 + S2)
effects:
  friction: {}
  flexibility: {}
