"""Planning: kinematics, trajectories, collision, grasps, force model, milling toolpaths."""
