# about 30-60k DOF
name: desktop
size: 18.0
size_chamber: 9.0
refine_distance: 30.0
