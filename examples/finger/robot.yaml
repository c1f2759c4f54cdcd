# A pneumatic bending finger: a silicone body with a strain-limiting plate set into a pocket
# near its bottom face, clamped at its base, with two chambers in a row above the plate that
# one input pressurizes. Pressure lengthens the top and the finger curls toward -z.
# The parts are STEP files made by `eelrom example finger examples/finger`.
name: finger
units: mm                       # lengths in this file and in the STEP files
parts:                          # body parts: each a region with its material
  - file: parts/body.step       # has the front chamber cut out and a pocket for the plate
    region: silicone
    material: {young: 600, poisson: 0.45, density: 1070}     # kPa, -, kg/m^3
  - file: parts/plate.step      # set into the body's pocket: the interfaces are fused
    region: layer
    material: {young: 6000, poisson: 0.45, density: 1200}
  - file: parts/clamp.step      # touches the body's base face
    region: clamp
    material: {young: 60000, poisson: 0.35, density: 1250}
chambers:                       # cavities: cut out of the parts where they still fill them
  - {name: front, file: parts/chamber_front.step}
  - {name: back, file: parts/chamber_back.step}
inputs:                         # input j pressurizes its chambers (kPa)
  - {chambers: [front, back], min_pressure: 0}   # no vacuum
fixed:
  plane: {axis: x, side: min}   # the clamp's back face
outputs:
  centerline: {n: 8, axis: x, start: min}        # 8 points from the clamp to the tip
  coordinates: [x, z]
  nodes_per_point: 12
mesh:
  size: 4.0
  size_chamber: 2.0
  refine_distance: 4.0
  tolerance: 0.001
calibration:                    # A_H: the static pressure that bends the finger by 3 deg
  input: 0
  bend_deg: 3.0
  between: [[0, 0, 1], [80, 0, 1]]
  plane: [x, z]
