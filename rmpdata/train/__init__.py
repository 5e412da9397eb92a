"""The compact trainer (the only package that imports torch; extra ``train``).

Modules: :mod:`~rmpdata.train.config` (frozen configs, named presets, TOML; no torch),
:mod:`~rmpdata.train.samples` (one part -> every sample as numpy arrays; no torch),
:mod:`~rmpdata.train.data` (torch Dataset, collate, sampler), :mod:`~rmpdata.train.model`,
:mod:`~rmpdata.train.losses`, :mod:`~rmpdata.train.loop` (``train``), :mod:`~rmpdata.train.checkpoints`,
:mod:`~rmpdata.train.predict` (``predict_dataset``). The commands are in :mod:`rmpdata.cli.train`
(``rmpdata train`` / ``rmpdata predict``). Importing this package imports nothing heavy.
"""
