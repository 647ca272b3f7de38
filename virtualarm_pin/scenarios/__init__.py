"""Bundled scenarios of the paper's experiments, addressed as ``paper:<name>``."""
