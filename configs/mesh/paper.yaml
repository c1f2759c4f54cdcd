# about 243k DOF, like the study's SOFA mesh (n = 243,789)
name: paper
size: 11.0
size_chamber: 5.5
refine_distance: 30.0
