# The robot as built, one difference at a time and at two sizes: the plants of the robustness
# experiment, on which its results are reported. The controllers' defaults were chosen on
# other sizes and other references (tuning.yaml; docs/design.md, "Controllers for the robot
# as built"). Each run designs its controller on the nominal model.
- {name: nominal}
- {name: moduli-x0.8, moduli_scale: 0.8}
- {name: moduli-x1.25, moduli_scale: 1.25}
- {name: mass-x1.25, mass_scale: 1.25}
- {name: mass-x1.5, mass_scale: 1.5}
- {name: gain-x0.9, input_gain: 0.9}
- {name: gain-x1.1, input_gain: 1.1}
- {name: lag-20ms, regulator_lag: 0.02}
- {name: lag-50ms, regulator_lag: 0.05}
- {name: input-delay-1, input_delay: 1}
- {name: input-delay-2, input_delay: 2}
- {name: measurement-delay-1, measurement_delay: 1}
- {name: measurement-delay-2, measurement_delay: 2}
- {name: noise-0.2mm, noise_std: 0.2}
- {name: noise-0.5mm, noise_std: 0.5}
- {name: capture-50Hz, measurement_period: 2}
- {name: capture-12.5Hz, measurement_period: 8}
