# tests: short trials, a fixed A_H so no calibration runs
steps: 20
trials:
  amplitude_high: 10.0
run_trials: [40, 17]
