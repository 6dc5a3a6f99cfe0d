"""Running specs: prepare and execute runs, the local pool and Dask, K sweeps, the
thesis reproduction."""
