# The full study (`make reproduce`): desktop mesh, all 40 trials. On two cores a trial takes
# about 2 min in a worker and a closed loop of 501 steps 1.5 to 3 min (`eelrom status`), so
# the 685 closed loops (the study's 241, 444 on robots as built) are most of the study's time.
name: paper
description: the study on the desktop mesh
execution: {executor: local, workers: 2}
mesh: {base: mesh/desktop}
simulate: {base: sim/paper}
train: {base: rom/paper}
control: {base: control/paper}
