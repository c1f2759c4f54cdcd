"""Reduced-order model predictive control: the QP, references, the closed loop and metrics."""

from .mpc import MPC, antagonistic_map

__all__ = ["MPC", "antagonistic_map"]
