"""The control law's pieces: tasks, potentials, limits, obstacles, paths, the multiplier, the subsystem."""
