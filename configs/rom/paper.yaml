# The study's sweep: r = 2..20 on 1, 2 and 3 training trials (30 LOpInf, 30 DMDc),
# ERA on trial 40 (the study's 10) plus ERA on the three trials pooled by OKID (an extra).
lopinf: {r: [2, 4, 6, 8, 10, 12, 14, 16, 18, 20], trial_sets: [[40], [40, 17], [40, 17, 36]]}
dmdc: {r: [2, 4, 6, 8, 10, 12, 14, 16, 18, 20], trial_sets: [[40], [40, 17], [40, 17, 36]]}
era: {r: [2, 4, 6, 8, 10, 12, 14, 16, 18, 20], trial_sets: [[40], [40, 17, 36]]}
