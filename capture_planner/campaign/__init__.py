"""Monte Carlo dispersion campaigns of the headless closed loop, run on Dask distributed."""
