"""The parametric eel through both robot-file paths, against the parametric mesh at the same sizes.

1. CAD: eelrom writes the eel as STEP parts (silicone pieces with their cavities cut, layer
   slabs, couples, one solid per chamber) and a robot file; the mesh stage imports them.
   Printed: region volumes and cavity volumes against the parametric mesh, and the static bend
   of segment 1 under the antagonistic pressure that bends the parametric mesh by --target deg.
2. SOFA files: the CAD path's volume mesh as ``volume.msh`` and each chamber's solid tessellated
   to an STL on its own; printed: cavity volumes and total pressure load per chamber against the
   CAD path.
3. One STEP assembly: every body piece in one file (parts take their solids by index), no
   chamber files (each chamber is the cavity containing a point); printed: region and cavity
   volumes and the segment bend against the parametric mesh.

    python benchmarks/bench_robot_roundtrip.py [--mesh tiny|quick]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
from pathlib import Path

from eelrom.config import load_plan
from eelrom.mesh.examples import eel_round_trip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default="tiny", choices=["tiny", "quick", "desktop"])
    ap.add_argument("--target", type=float, default=None, help="bend of segment 1 (deg); default 3 on the "
                    "tiny mesh (its smooth chambers carry no more), else the study's 15")
    args = ap.parse_args()
    target = args.target or (3.0 if args.mesh == "tiny" else 15.0)
    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}, python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as d:
        r = eel_round_trip(load_plan(None, [f"mesh.base=mesh/{args.mesh}"]).mesh.params(), Path(d), target,
                           assembly=True)
    print(f"mesh {args.mesh}: parametric {r['param_nodes']} nodes in {r['param_s']:.1f} s, "
          f"CAD parts {r['cad_nodes']} nodes in {r['cad_s']:.1f} s")
    print("region volume, CAD / parametric - 1: " + ", ".join(f"{v:.2e}" for v in r["region_rel"]))
    print(f"cavity volume, largest |CAD / parametric - 1|: {r['cavity_cad_rel']:.2e}")
    print(f"segment 1 bend at A_H = {r['a_high']:.4g} kPa: parametric {r['bend_param']:.3f} deg, "
          f"CAD {r['bend_cad']:.3f} deg, ratio - 1 = {r['bend_rel']:.2e}")
    print(f"SOFA files (volume.msh + chamber STL) against CAD: cavity volume {r['cavity_sofa_rel']:.2e}, "
          f"total pressure load {r['load_sofa_rel']:.2e}")
    print(f"one STEP assembly, chambers as cavities by point ({r['assembly_nodes']} nodes): region volume / "
          "parametric - 1: " + ", ".join(f"{v:.2e}" for v in r["assembly_region_rel"])
          + f"; cavity volume, largest |ratio - 1|: {r['assembly_cavity_rel']:.2e}; segment 1 bend "
          f"{r['bend_assembly']:.3f} deg, ratio - 1 = {r['bend_assembly_rel']:.2e}")


if __name__ == "__main__":
    main()
