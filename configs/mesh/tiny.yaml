# tests: a few hundred nodes, seconds per trial
name: tiny
size: 90.0
size_chamber: 45.0
refine_distance: 30.0
