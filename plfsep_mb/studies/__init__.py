"""Studies over many runs: dispersions, Monte Carlo on dask, calibration."""
