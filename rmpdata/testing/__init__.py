"""Code shared by the tests and the benchmarks, never by the library itself: the plain-Python metric
oracle (:mod:`~rmpdata.testing.metric_oracle`), metric inputs (:mod:`~rmpdata.testing.metric_inputs`) and
tiny hand-made tables (:mod:`~rmpdata.testing.factories`)."""
