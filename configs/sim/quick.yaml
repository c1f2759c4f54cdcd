# the default plan: the three training trials and one control test trial, full length
steps: 1000
trials:
  amplitude_high: auto
  target_bend_deg: 15.0
run_trials: [40, 17, 36, 39]
