"""Code shared by the tests and the benchmarks, never by the library itself.

The plain-Python metric oracle (:mod:`~rmpdata.testing.metric_oracle`), metric inputs
(:mod:`~rmpdata.testing.metric_inputs`) and the scene factory with its table pieces
(:mod:`~rmpdata.testing.factories`).
"""
