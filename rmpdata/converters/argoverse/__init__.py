"""Argoverse 1 and 2: shared table building (:mod:`~rmpdata.converters.argoverse.common`), the two
converters (:mod:`~rmpdata.converters.argoverse.av1`, :mod:`~rmpdata.converters.argoverse.av2`), AV1 city maps
(:mod:`~rmpdata.converters.argoverse.av1_map`) and the native writers (:mod:`~rmpdata.converters.argoverse.writers`)."""
