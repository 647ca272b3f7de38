"""Robot models: loading URDF and MJCF, the chain, virtual end-effector frames, arm descriptions."""
