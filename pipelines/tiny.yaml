# CI-sized end-to-end plan: seconds per stage.
name: tiny
description: tiny mesh, two 20-step trials
mesh: {base: mesh/tiny}
simulate: {base: sim/tiny}
train:
  lopinf: {r: [2, 4], trial_sets: [[40], [40, 17]]}
  dmdc: {r: [2, 4], trial_sets: [[40]]}
  era: {r: [2, 4], trial_sets: [[40], [40, 17]]}
control:
  controllers: [{method: lopinf, r: 4, trials: [40, 17]}]
  feasible_trials: [17]
  steps: 20
  horizon: 10
  experiments:
    - {name: equal}
    - {name: posterior, weighting: posterior}
    - name: r_sweep
      controllers: [{method: lopinf, r: 2, trials: [40, 17]}, {method: lopinf, r: 4, trials: [40, 17]}]
