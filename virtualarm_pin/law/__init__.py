"""The control law: the term interface, one module per kind of term, paths, the multiplier, the subsystem."""
