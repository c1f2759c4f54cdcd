# The parametric eel imported back from its STEP parts:
#   eelrom example eel examples/eel-cad --preset quick    # parts/*.step and robot.yaml
#   eelrom run examples/eel-cad/plan.yaml
# The quick plan's trials, ROMs and best-case controllers on the robot the robot file describes.
name: eel-cad
description: the eel from STEP parts through the quick plan's trials, ROMs and feasible-reference MPC
mesh:
  robot: robot.yaml
simulate:
  base: sim/quick
  trials: {amplitude_high: 83.47}   # the quick mesh's calibrated A_H (kPa): the robot file has no target
train: {base: rom/quick}
control:
  reference: feasible
  feasible_trials: [39]
