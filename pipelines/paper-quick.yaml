# The whole study on the quick mesh: the paper plan's 40 trials, 81 ROMs, 80 estimates, the
# study's 241 closed loops and 444 on robots as built, on the ribbed 6,330-DOF mesh of the
# default plan instead of the desktop one. Every figure of the report; on two cores the study's
# experiments are about 5.5 h of worker time (`eelrom status`: the loops 3.8 h, the trials 1 h),
# and a loop on a robot as built 5-10 s more.
name: paper-quick
description: the study on the quick mesh
execution: {executor: local, workers: 2}
mesh: {base: mesh/quick}
simulate: {base: sim/paper}
train: {base: rom/paper}
control: {base: control/paper}
