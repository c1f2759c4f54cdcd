# the default plan: full-length trials for training and control tests
steps: 1000
trials:
  amplitude_high: auto
  target_bend_deg: 8.0
run_trials: [40, 17, 36, 4, 6, 12, 19, 22, 26, 33, 39]
