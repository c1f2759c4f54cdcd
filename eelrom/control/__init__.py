"""Reduced-order model predictive control: the QP, the deployed controller, references, the closed loop
and metrics."""

from .controller import Controller
from .mpc import MPC, antagonistic_map

__all__ = ["Controller", "MPC", "antagonistic_map"]
