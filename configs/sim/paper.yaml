# the study: all 40 trials of Table I, 1000 steps of 0.01 s
steps: 1000
trials:
  amplitude_high: auto
  target_bend_deg: 15.0
