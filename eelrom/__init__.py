"""eelrom: dynamic shape control of an eel-inspired soft robot from simulation data.

The package is organised as one subpackage per part of the study
(``mesh``: making the robot's mesh, ``fem``: the finite-element testbench, ``rom``:
data-driven reduced-order models, ``estimation``: observers and prediction error,
``control``: reduced-order MPC, ``report``: figures) plus the pipeline spine
(``schema``, ``config``, ``store``, ``parallel``, ``stages``, ``cli``).
"""

__version__ = "0.1.0"
