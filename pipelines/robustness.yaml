# Beyond the paper: the robot as built, on the quick mesh. The best-case controllers (ERA r = 10,
# DMDc r = 2, LOpInf r = 18), designed on the nominal model, track the eight feasible test references
# on 17 robots that differ from the model one way at a time (configs/plants/robustness.yaml), and the
# 20 physical-robot references on a pressure-regulated robot with motion capture (configs/plants/rig.yaml).
# 468 closed loops; `eelrom status robustness` gives the time left.
name: robustness
description: quick mesh; the best-case controllers against robots that differ from their model
execution: {executor: local, workers: 2}
mesh: {base: mesh/quick}
simulate:
  base: sim/quick
  run_trials: [40, 17, 36, 4, 6, 12, 19, 22, 26, 33, 39]
train:
  lopinf: {r: [18], trial_sets: [[40, 17, 36]]}
  dmdc: {r: [2], trial_sets: [[40]]}
  era: {r: [10], trial_sets: [[40]]}
control:
  experiments:
    - name: robustness
      plants: robustness
    - name: rig_physical
      reference: physical
      plants: rig
