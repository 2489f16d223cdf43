# The paper's reference model: all bodies rigid, all joints ideal (section 2).
scenario:
  name: reference
  description: ideal rigid model, no friction, no clearance
effects: {}
