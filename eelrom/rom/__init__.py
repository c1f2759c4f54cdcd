"""Data-driven linear reduced-order models: LOpInf, DMDc, ERA/OKID."""

from .base import LinearROM, zero_order_hold
from .basis import PODBasis, pod_basis
from .dmdc import fit_dmdc
from .era import fit_era
from .lopinf import fit_lopinf

__all__ = ["LinearROM", "zero_order_hold", "PODBasis", "pod_basis", "fit_lopinf", "fit_dmdc", "fit_era"]
