# The plants the controllers' defaults are chosen on (benchmarks/bench_robustness.py): other
# sizes than the robustness experiment's, on other references than its test trials.
- {name: nominal}
- {name: moduli-x0.7, moduli_scale: 0.7}
- {name: moduli-x1.4, moduli_scale: 1.4}
- {name: lag-80ms, regulator_lag: 0.08}
- {name: input-delay-3, input_delay: 3}
- {name: noise-1mm, noise_std: 1.0}
