"""Benchmarks that print figures: ``core`` (plume and simulator throughput), ``search``
(the localization benchmark over seeded scenario sets), ``system`` (Zenoh latency, loop
jitter, CPU and memory of real processes)."""
