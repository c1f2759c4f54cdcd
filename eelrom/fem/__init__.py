"""The finite-element testbench: corotational tetrahedra (``model``, ``kernels``), follower
pressure (``pressure``), the linear solves (``linear_solve``), backward Euler (``simulator``), the
study's trials and the calibration of their amplitude (``trials``), on the meshed robot
(``robot_mesh``) with plain settings (``params``). It imports nothing of eelrom but its errors."""
