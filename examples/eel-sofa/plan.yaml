# The parametric eel imported from a SOFA scene's files (a volume mesh and one STL per chamber):
#   eelrom example eel-sofa examples/eel-sofa --preset quick   # volume.msh, chamber*.stl and robot.yaml
#   eelrom run examples/eel-sofa/plan.yaml
# The quick plan's trials, ROMs and best-case controllers on the robot the robot file describes.
name: eel-sofa
description: the eel from a volume mesh and chamber STLs through the quick plan's trials, ROMs and feasible-reference MPC
mesh:
  robot: robot.yaml
simulate:
  base: sim/quick
  trials: {amplitude_high: 83.47}   # the quick mesh's calibrated A_H (kPa): the robot file has no target
train: {base: rom/quick}
control:
  reference: feasible
  feasible_trials: [39]
