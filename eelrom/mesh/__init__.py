"""Making the robot's mesh: the parametric eel (``geometry``), CAD parts fragmented into one mesh
(``cad``), an imported volume mesh with chamber surfaces (``volume_import``), all read from a robot
file (``robot_file``, ``from_file``), and the example robots' CAD (``examples``). What it makes is a
:class:`~eelrom.fem.robot_mesh.RobotMesh`, the FEM's input."""
