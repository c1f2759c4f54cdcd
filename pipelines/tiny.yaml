# CI-sized end-to-end plan: seconds per stage.
name: tiny
description: tiny mesh, two 20-step trials
mesh: {base: mesh/tiny}
simulate: {base: sim/tiny}
