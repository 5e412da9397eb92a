"""Argoverse 1 and 2: the two converters, their readers, shared table building and the native writers.

Shared table building: :mod:`~rmpdata.converters.argoverse.common`; the converters
:mod:`~rmpdata.converters.argoverse.av1` (CSV rows: :mod:`~rmpdata.converters.argoverse.av1_csv`, city maps:
:mod:`~rmpdata.converters.argoverse.av1_map`) and :mod:`~rmpdata.converters.argoverse.av2` (map archives:
:mod:`~rmpdata.converters.argoverse.av2_map`); the native writers: :mod:`~rmpdata.converters.argoverse.writers`.
"""
