# The default plan (`eelrom run`): a coarse mesh, the study's training trials 40/17/36,
# one of its control test trials (39), the ROMs it uses for control, and the best-case
# controllers on that feasible reference.
name: quick
description: ribbed quick mesh, training trials 40/17/36, test trial 39, best-case controllers
execution: {executor: local, workers: 2}
mesh: {base: mesh/quick}
simulate: {base: sim/quick}
train: {base: rom/quick}
control:
  reference: feasible
  feasible_trials: [39]
