# The default plan (`eelrom run`): a coarse mesh and the trials the study trains and tests on.
name: quick
description: coarse mesh, training trials 40/17/36 and the eight control test trials
mesh: {base: mesh/quick}
simulate: {base: sim/quick}
train: {base: rom/quick}
