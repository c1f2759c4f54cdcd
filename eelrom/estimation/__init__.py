"""State observers and the open/closed-loop prediction error of ROMs."""

from .coverage import OUTSIDE, coverage, input_span, outside_fraction
from .evaluate import closed_loop, open_loop, relative_error
from .observer import default_poles, kalman_gain, luenberger_gain

__all__ = ["luenberger_gain", "kalman_gain", "default_poles", "open_loop", "closed_loop", "relative_error",
           "input_span", "outside_fraction", "coverage", "OUTSIDE"]
