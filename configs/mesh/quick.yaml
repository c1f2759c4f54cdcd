# the default plan's mesh
name: quick
size: 45.0
size_chamber: 22.0
refine_distance: 30.0
