"""Partial-observability splits: corruption generators, pipelines and presets, mask files, suites.

Typical use::

    from rmpdata.masking import mask_dataset, export_mask, apply_mask, make_suite

    summary = mask_dataset("womd", "womd-rmp70", preset="rmp70", seed=0)
    print(summary.observed_fraction)

See ``docs/masking.md`` for the generators, the pipeline file format and the CLI.
"""

from rmpdata.masking.config import (
    GENERATORS,
    ConfigError,
    Downsample,
    DropAgent,
    IdSwitch,
    Noise,
    Occlusion,
    Pipeline,
    RandomSteps,
    Truncate,
    load_pipeline,
    load_preset,
    preset_names,
)
from rmpdata.masking.distributions import IntDistribution
from rmpdata.masking.maskfile import apply_mask, export_mask
from rmpdata.masking.split import MaskSummary, corrupt_part, make_split, mask_dataset
from rmpdata.masking.suite import make_suite

__all__ = [
    "GENERATORS",
    "ConfigError",
    "Downsample",
    "DropAgent",
    "IdSwitch",
    "IntDistribution",
    "MaskSummary",
    "Noise",
    "Occlusion",
    "Pipeline",
    "RandomSteps",
    "Truncate",
    "apply_mask",
    "corrupt_part",
    "export_mask",
    "load_pipeline",
    "load_preset",
    "make_split",
    "make_suite",
    "mask_dataset",
    "preset_names",
]
