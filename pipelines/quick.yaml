# The default plan (`eelrom run`): a coarse mesh, the study's training trials 40/17/36,
# two of its control test trials, the ROMs it uses for control, and the best-case
# controllers on two feasible references.
name: quick
description: coarse mesh, training trials 40/17/36, test trials 33/39, best-case controllers
execution: {executor: local, workers: 2}
mesh: {base: mesh/quick}
simulate: {base: sim/quick}
train: {base: rom/quick}
control:
  reference: feasible
  feasible_trials: [33, 39]
