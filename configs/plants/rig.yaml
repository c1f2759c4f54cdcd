# A pressure-regulated robot with motion capture, everything at once: softer silicone than the
# model, a heavier body, regulators that deliver 5% below their command with a 50 ms lag,
# one step of delay each way, 0.5 mm of marker noise and a 12.5 Hz capture (the study's
# robot was tracked at 12 Hz).
- name: rig
  moduli_scale: {silicone: 0.85}
  mass_scale: 1.1
  input_gain: 0.95
  regulator_lag: 0.05
  input_delay: 1
  measurement_delay: 1
  noise_std: 0.5
  measurement_period: 8
