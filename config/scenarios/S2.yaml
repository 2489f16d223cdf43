# Paper Scenario 2: rods 2 and 3 of every arm elastic (steel, E = 210 GPa), everything else rigid
# and ideal. Rigid finite elements with bending springs, parameters in config/effects.yaml.
scenario:
  name: S2
  description: elastic rods 2 and 3 of every arm (steel, rigid finite elements)
effects:
  flexibility: {}
