"""Work over many runs: Dask sweeps, the paper's experiments, rank and fault analysis."""
