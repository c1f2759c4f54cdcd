# The choices as the paper's text states them, where its text and the study's code differ
# (docs/differences.md). Sections of a plan and --set still win over these.
simulate:
  trials:
    phases_deg: [0.0, 120.0, 240.0]     # Sec. V: phi = 0, 120, 240 deg
control:
  feasible_steps: 1000                  # feasible runs as long as the trials (10 s), scored whole
  previous_input: applied               # Eq. (rompc): u_{-1} = u_k
  observer_timing: predictor
  # the study's controller: its observer and weights, no disturbance model, the fits as trained
  observer: luenberger
  disturbance_gain: 0.0
  disturbance_model: constant
  weights: study
  max_spectral_radius: null
  back_off: false
  guard_window: 0.0
  check_threshold: null
