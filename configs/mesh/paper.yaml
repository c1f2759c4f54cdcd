# aiming at about 243k DOF like the study's SOFA mesh (n = 243,789): scaled from the desktop
# preset (35.5k DOF at 18/9 mm) as DOF ~ size^-3; not yet meshed on this machine
name: paper
size: 9.5
size_chamber: 4.75
refine_distance: 30.0
