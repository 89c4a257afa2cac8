"""Dask sweeps: a TOML spec of points, their run, the results file and its plots."""
