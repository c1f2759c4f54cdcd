# The quick plan: the paper's best-case and control-sweep ROMs only.
lopinf: {r: [2, 10, 18], trial_sets: [[40], [40, 17], [40, 17, 36]]}
dmdc: {r: [2, 10, 18], trial_sets: [[40], [40, 17], [40, 17, 36]]}
era: {r: [2, 10, 18], trial_sets: [[40]]}
