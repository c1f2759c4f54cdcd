# about 35k DOF (35,469 measured)
name: desktop
size: 18.0
size_chamber: 9.0
refine_distance: 30.0
