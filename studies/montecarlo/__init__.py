"""Monte Carlo robustness: uncertainty specs, sampling, a chunked Dask engine, reports, replay."""
