# the default plan's mesh: 3,384 DOF (measured); about 20-25 ms per step on an idle 2-core machine
name: quick
size: 75.0
size_chamber: 38.0
refine_distance: 30.0
