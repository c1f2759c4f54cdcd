# about 243k DOF like the study's SOFA mesh (n = 243,789): 223,638 DOF, 304,066 tets measured (48 s to mesh)
name: paper
size: 8.4
size_chamber: 4.2
refine_distance: 30.0
