"""Derived features: map segments (:mod:`~rmpdata.features.segments`), relative motion of agents to the map
(:mod:`~rmpdata.features.relative`) and their compiled kernels (:mod:`~rmpdata.features.kernels`)."""
