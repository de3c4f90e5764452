"""Robustness sweeps: sample perturbed flights, run them on Dask, report."""
