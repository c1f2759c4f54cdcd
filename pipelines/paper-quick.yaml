# The whole study on the quick mesh: the paper plan's 40 trials, 81 ROMs, 80 estimates and
# 241 closed loops with the study's controller settings, on the ribbed 6,330-DOF mesh of the
# default plan instead of the desktop one. Every figure of the report; on two cores about 5.5 h
# of worker time (`eelrom status`: the loops 3.8 h, the trials 1 h), under 3 h with 2 workers.
name: paper-quick
description: the study on the quick mesh
execution: {executor: local, workers: 2}
mesh: {base: mesh/quick}
simulate: {base: sim/paper}
train: {base: rom/paper}
control: {base: control/paper}
