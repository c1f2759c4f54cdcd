# The full study (`make reproduce`): desktop mesh, all 40 trials.
name: paper
description: the study on the desktop mesh
execution: {executor: local, workers: 2}
mesh: {base: mesh/desktop}
simulate: {base: sim/paper}
train: {base: rom/paper}
control: {base: control/paper}
