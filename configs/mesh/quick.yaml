# the default plan's mesh: about 3.5k DOF, a 1000-step trial in about 20-25 s on 2 cores
name: quick
size: 75.0
size_chamber: 38.0
refine_distance: 30.0
