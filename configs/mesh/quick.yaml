# the default plan's mesh: ribbed chambers (3 ribs of 15 mm), 6,330 DOF (measured)
name: quick
size: 75.0
size_chamber: 30.0
refine_distance: 30.0
