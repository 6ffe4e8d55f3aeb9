"""crane-soak: the latency soak test (issue 6) and its same-run baselines."""
