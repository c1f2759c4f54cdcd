# The finger from CAD to a tracking controller:  eelrom example finger examples/finger
#                                                eelrom run examples/finger/plan.yaml
name: finger
description: a pneumatic finger from STEP parts (two chambers on one input), its ROMs and a reduced-order MPC
mesh:
  robot: robot.yaml             # relative to this plan
simulate:
  steps: 400                    # 4 s per trial
  integrator: {dt: 0.01}
  trials:
    amplitude_high: auto        # calibrated: robot.yaml's 3 deg bend
    schedule:                   # trial n is entry n; per input, in units of A_H: A_H (offset + amplitude sin)
      - {frequency: 0.25, amplitude: [0.5], offset: [0.5]}
      - {frequency: 0.5, amplitude: [0.5], offset: [0.5]}
      - {frequency: 1.0, amplitude: [0.5], offset: [0.5]}
      - {frequency: 2.0, amplitude: [0.5], offset: [0.5]}
      - {frequency: 0.5, amplitude: [0.25], offset: [0.25]}
      - {frequency: 1.0, amplitude: [0.25], offset: [0.25]}
      - {frequency: 1.5, amplitude: [0.4], offset: [0.5]}
      - {frequency: 0.75, amplitude: [0.3], offset: [0.7]}
      - {frequency: 4.0, amplitude: [0.5], offset: [0.5]}   # faster than the rest: it shows the inertia
train:
  lopinf: {r: [2, 4, 6, 8], trial_sets: [[3], [3, 1], [9], [9, 3]]}
  dmdc: {r: [2, 4, 6], trial_sets: [[3], [3, 1], [9], [9, 3]], projection_rank: 100}
  era: {r: [2, 4, 6], trial_sets: [[3], [3, 1], [9], [9, 3]]}
control:
  reference: feasible
  feasible_trials: [5, 7]
  controllers:
    # r = 4: the lowest held-out e_y of the sweep; trial 9: the training trial that tracked best on
    # trials 2, 4, 6 and 8 (docs/design.md); trials 5 and 7 are the test references
    - {method: lopinf, r: 4, trials: [9]}
    - {method: dmdc, r: 4, trials: [9]}
    - {method: era, r: 4, trials: [9]}
  horizon: 100
  tracked_axis: z
  # weights relative to the training outputs' spread and to u_max (control.weights: relative), as for the eel
