"""Derived features: map segments, relative motion of agents to the map, and their compiled kernels.

Map segments: :mod:`~rmpdata.features.segments` (with :mod:`~rmpdata.features.segment_config` and
:mod:`~rmpdata.features.segment_points`); relative motion: :mod:`~rmpdata.features.relative` (with
:mod:`~rmpdata.features.relative_maths`); kernels: :mod:`~rmpdata.features.kernels`.
"""
