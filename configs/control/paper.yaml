# The study's control experiments (paper Sec. VII). Runs shared between experiments
# (same controller, reference and weights) are made once.
experiments:
  # best-case controllers on the eight feasible references, equal weighting (Fig. 5)
  - name: best_feasible
  # the same controllers on references from the training trials (Fig. 5d.i)
  - name: best_training
    feasible_trials: [40, 17, 36]
  # beyond the paper: the best-case LOpInf with a single-segment trial (5) added to its training set,
  # which then spans all three input directions (docs/differences.md, "Findings beyond the paper")
  - name: span_completed
    controllers:
      - {method: lopinf, r: 18, trials: [40, 17, 36, 5]}
  # e_r vs r: each method at r = 2, 10, 18 trained on trial 40 (Fig. 5a)
  - name: r_sweep
    controllers:
      - {method: era, r: 2, trials: [40]}
      - {method: era, r: 10, trials: [40]}
      - {method: era, r: 18, trials: [40]}
      - {method: dmdc, r: 2, trials: [40]}
      - {method: dmdc, r: 10, trials: [40]}
      - {method: dmdc, r: 18, trials: [40]}
      - {method: lopinf, r: 2, trials: [40]}
      - {method: lopinf, r: 10, trials: [40]}
      - {method: lopinf, r: 18, trials: [40]}
  # e_r vs training data at r = 18 (Fig. 5b); ERA identifies from one trial in the study
  - name: data_sweep
    controllers:
      - {method: era, r: 18, trials: [40]}
      - {method: dmdc, r: 18, trials: [40]}
      - {method: dmdc, r: 18, trials: [40, 17]}
      - {method: dmdc, r: 18, trials: [40, 17, 36]}
      - {method: lopinf, r: 18, trials: [40]}
      - {method: lopinf, r: 18, trials: [40, 17]}
      - {method: lopinf, r: 18, trials: [40, 17, 36]}
  # equal vs posterior weighting of the best-case controllers (Fig. 5c)
  - name: posterior_weighting
    weighting: posterior
  # bio-inspired gaits (Fig. 6) on the study's grid: its batch script runs alpha = 3.5 only
  - name: bio
    reference: bio
    bio: {amplitude: 30.0, alpha: [3.5], frequency: [0.5, 1.0], wavenumber: [0.5, 1.0, 1.5]}
  # the paper's Table II grid, alpha in {1, 3.5} (its alpha = 3.5 runs are the ones above)
  - name: bio_paper_grid
    reference: bio
    bio: {amplitude: 30.0, alpha: [1.0, 3.5], frequency: [0.5, 1.0], wavenumber: [0.5, 1.0, 1.5]}
  # physical-robot references, synthetic from the recipe (Fig. 7-8)
  - name: physical
    reference: physical
  # beyond the paper: the robot as built. The best-case controllers, designed on the nominal model,
  # against FEM robots that differ from it one way at a time, at two sizes (configs/plants/robustness.yaml)
  - name: robustness
    plants: robustness
  # the physical-robot references on a pressure-regulated robot with motion capture, every difference at
  # once (configs/plants/rig.yaml): the sim-to-real version of Figs. 7-8
  - name: rig_physical
    reference: physical
    plants: rig
