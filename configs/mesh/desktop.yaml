# desktop scale: 44,436 DOF, 54,201 tets measured with the ribbed chambers
name: desktop
size: 18.0
size_chamber: 9.0
refine_distance: 30.0
