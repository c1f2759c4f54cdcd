# tests: a few hundred nodes, seconds per trial; smooth chambers (ribbed slots need finer elements)
name: tiny
size: 90.0
size_chamber: 45.0
refine_distance: 30.0
geometry: {chamber_ribs: 0}
