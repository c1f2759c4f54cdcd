# The full study (`make reproduce`): desktop mesh, all 40 trials. On two cores the trials are
# about 4.6 h of worker time (`eelrom status`) and the 241 closed loops several times that.
name: paper
description: the study on the desktop mesh
execution: {executor: local, workers: 2}
mesh: {base: mesh/desktop}
simulate: {base: sim/paper}
train: {base: rom/paper}
control: {base: control/paper}
