# Beyond the paper: the study's training trials (40, 17, 36) drive all three segments alike at
# phases 0/120/240 deg, so their segment inputs sum to zero and miss one of the three input
# directions. This plan trains the same ROMs with one single-segment trial (5) added and tracks the
# eight feasible references with both, on the quick mesh (about 25 min on 2 cores).
name: span
description: quick mesh; ROMs trained on 40/17/36 against 40/17/36/5 (a single-segment trial completes the input span)
execution: {executor: local, workers: 2}
mesh: {base: mesh/quick}
simulate:
  base: sim/quick
  run_trials: [40, 17, 36, 5, 4, 6, 12, 19, 22, 26, 33, 39]
train:
  lopinf: {r: [18], trial_sets: [[40, 17, 36], [40, 17, 36, 5]]}
  dmdc: {r: [10], trial_sets: [[40, 17, 36], [40, 17, 36, 5]]}
  era: {r: [], trial_sets: [[40]]}
control:
  feasible_trials: [4, 6, 12, 19, 22, 26, 33, 39]
  controllers:
    - {method: lopinf, r: 18, trials: [40, 17, 36]}
    - {method: lopinf, r: 18, trials: [40, 17, 36, 5]}
