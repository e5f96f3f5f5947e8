"""Planning: kinematics, trajectories, collision, grasps, force model, milling toolpaths.

- ``robots``: published geometry and limits of the AUBO i5 and the KR 270 R2700 (one place).
- ``kinematics``: forward kinematics and closed-form IK (OPW for the KUKA, UR-type for the
  AUBO) returning every solution, batched.
- ``trajectory``: ruckig jerk-limited joint motion, straight Cartesian segments, the
  quintic baseline of paper 001 (``bench.trajectory`` compares them).
- ``collision``: capsule–box distances of robot links against the cell along a path.
- ``finray``: paper 001's Fin Ray force model (Eq. 3–9, Tables 14 and 17).
- ``tool_grasp``: grasp, force plan and waypoints for a detected tool.
- ``log_model``: log centre line, radius, knots and design joints from a scanned mesh.
- ``moead``: vectorised, constrained MOEA/D on pymoo's building blocks.
- ``log_grasp``: paper 000's six objectives and three screening criteria over (d, L, θ).
- ``log_select``: online choice of the best stored log grasp in the scene.
- ``milling``: half-lap pocket toolpaths and the milling robot's joint paths.
"""
