# The choices as the study's own dataset and control scripts make them, where they differ
# from its paper's text (docs/differences.md). Sections of a plan and --set still win.
simulate:
  trials:
    phases_deg: [0.0, -120.0, -240.0]   # the dataset script: a wave running head to tail
control:
  feasible_steps: 500                   # the feasible batch runs 5 s, scored over the run
  previous_input: zero                  # every solve gets u_{-1} = 0
  observer_timing: current              # the lagged innovation y_k - C x_{k-1}
  # the study's controller: its observer and weights, no disturbance model, the fits as trained
  observer: luenberger
  disturbance_gain: 0.0
  disturbance_model: constant
  weights: study
  max_spectral_radius: null
  back_off: false
  guard_window: 0.0
  check_threshold: null
