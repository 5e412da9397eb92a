"""Calibrate a pipeline from data: make the selected agents as (in)complete as a reference's other agents.

Public datasets select near-perfect histories for the agents they score. The ``realistic`` preset
corrupts those selected agents so that their observation profile matches the *non-selected* agents of a
reference dataset, per object type:

- the first observed history step (fitted as the ``truncate`` length ``history - first_step``);
- the number of interior gaps (between the first and last observed history step) per agent;
- the length of those gaps.

The reference population is the non-selected, non-SDC agents with at least one observed history step;
when the selected agents keep their current step (the default for predicted agents) only reference
agents observed at the current step count, because only those are comparable (a predictor is handed
agents that are visible now). Types with fewer than ``min_tracks`` reference agents use the pooled
distribution of all types. The fitted distributions are written into the pipeline (one generator per
type), so the split's manifest and mask file hold them and a recipient needs no reference.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rmpdata.arrays import IntArray
from rmpdata.dataset import Dataset, manifest_sha256
from rmpdata.dataset.grid import interior_gaps, observed_span
from rmpdata.dataset.schema import AGENT_KEY_COLUMNS, AGENT_TRACK_COLUMNS, OBJECT_TYPES, AgentSet
from rmpdata.masking.batch import TrackBatch, scenario_runs, track_batch
from rmpdata.masking.config import ConfigError, GeneratorConfig, Occlusion, Pipeline, Truncate
from rmpdata.masking.distributions import IntDistribution
from rmpdata.masking.generators import selected_tracks

MIN_TRACKS = 20
#: Samples a (type, span) cell needs before its own histogram is used.
MIN_CELL = 10
_READ_COLUMNS = (*AGENT_KEY_COLUMNS, "valid", *AGENT_TRACK_COLUMNS)


@dataclasses.dataclass
class ObservationProfile:
    """Histograms of a reference population, per object type code.

    Attributes (K = len(OBJECT_TYPES) + 1 type codes, S = H - 1 interior spans 0 .. H - 2):
        history_steps: H of the reference.
        tracks: (K,) int64 agents per type.
        lengths: (K, H + 1) int64 counts of ``H - first observed step``.
        span_tracks: (K, S) int64 agents per interior span (steps strictly between first and last observed).
        span_gap_counts: (K, S, H) int64 counts of the number of interior gaps, per span.
        span_gap_lengths: (K, S, H) int64 counts of interior gap lengths, per span.
    """

    history_steps: int
    tracks: IntArray
    lengths: IntArray
    span_tracks: IntArray
    span_gap_counts: IntArray
    span_gap_lengths: IntArray

    @classmethod
    def empty(cls, history_steps: int) -> ObservationProfile:
        """A profile with no tracks counted, for a history of ``history_steps`` steps."""
        k = len(OBJECT_TYPES) + 1
        h = history_steps
        s = max(h - 1, 1)
        z = np.zeros
        return cls(
            h,
            z(k, np.int64),
            z((k, h + 1), np.int64),
            z((k, s), np.int64),
            z((k, s, h), np.int64),
            z((k, s, h), np.int64),
        )


def selected_keep_current(config: GeneratorConfig) -> bool:
    """Whether the agents ``config`` selects keep their current step (so the reference must be seen now)."""
    if config.keep_current is None:
        return config.agents in (AgentSet.TARGETS, AgentSet.SCORED)
    return bool(config.keep_current)


def _population_key(config: GeneratorConfig) -> tuple[str, bool, bool]:
    return (config.agents, config.include_sdc, selected_keep_current(config))


def reference_profile(reference: Dataset, config: GeneratorConfig) -> ObservationProfile:
    """Histograms of the agents ``config`` does *not* select, over every part of ``reference``.

    Raises:
        ConfigError when the reference mixes history lengths or has no such agents.
    """
    lengths_seen = sorted(
        int(c) + 1 for c in reference.scenarios.select("current_step").unique().collect()["current_step"]
    )
    if len(lengths_seen) != 1:
        raise ConfigError(
            f"{reference.path}: a calibration reference must have one history length, has {lengths_seen}"
        )
    h = lengths_seen[0]
    profile = ObservationProfile.empty(h)
    for part in reference.parts:
        tables = reference.read_part(part, ["scenarios", "agents"], columns={"agents": list(_READ_COLUMNS)})
        where = f"{reference.path}/{part}"
        for run in scenario_runs(tables["scenarios"], tables["agents"], where):
            rows = tables["agents"].slice(run.row_start, run.row_stop - run.row_start)
            batch = track_batch(rows, run.scenario_ids, run.num_steps, run.current_step, 0, where=where)
            _add_to_profile(profile, batch, config)
    if profile.tracks.sum() == 0:
        raise ConfigError(
            f"{reference.path}: no non-selected agents to calibrate from (agents = {config.agents!r})"
        )
    return profile


def _add_to_profile(profile: ObservationProfile, batch: TrackBatch, config: GeneratorConfig) -> None:
    """Add the batch's reference population (see the module docstring) to the histograms."""
    h = profile.history_steps
    selected = selected_tracks(batch, dataclasses.replace(config, types=()))
    population = ~selected & ~batch.is_sdc & batch.valid.any(axis=1)
    # Selected agents that keep their current step are compared with reference agents seen now.
    if selected_keep_current(config):
        population &= batch.valid[:, -1]
    valid = batch.valid[population]
    codes = batch.type_code[population].astype(np.int64)
    first, last, _ = observed_span(valid)
    span = np.clip(last - first - 1, 0, profile.span_tracks.shape[1] - 1)
    profile.tracks += np.bincount(codes, minlength=profile.tracks.size)
    np.add.at(profile.lengths, (codes, h - first), 1)
    np.add.at(profile.span_tracks, (codes, span), 1)
    count, gap_rows, gap_len = interior_gaps(valid)
    np.add.at(profile.span_gap_counts, (codes, span, count), 1)
    np.add.at(profile.span_gap_lengths, (codes[gap_rows], span[gap_rows], gap_len), 1)


def _categorical(counts: IntArray, field: str) -> IntDistribution:
    """The distribution of the values (indices) with non-zero counts in ``counts`` (V,) int64."""
    values = np.flatnonzero(counts)
    return IntDistribution.categorical(values, counts[values].astype(np.float64), field=field)


def _span_distributions(
    own: IntArray, pooled: IntArray, field: str, fallback: IntDistribution
) -> tuple[IntDistribution, ...]:
    """One distribution per span from (S, H) int64 histograms, falling back where samples are few.

    ``own`` is the type's histograms, ``pooled`` all types'.

    The type's own where it has ``MIN_CELL`` samples, else all types', else the type's histogram over all
    spans, else ``fallback``.
    """
    marginal = own.sum(axis=0)
    out = []
    for w in range(own.shape[0]):
        if own[w].sum() >= MIN_CELL:
            out.append(_categorical(own[w], f"{field}[{w}]"))
        elif pooled[w].sum() >= MIN_CELL:
            out.append(_categorical(pooled[w], f"{field}[{w}]"))
        elif marginal.sum() > 0:
            out.append(_categorical(marginal, field))
        else:
            out.append(fallback)
    return tuple(out)


def _fitted(
    config: GeneratorConfig, profile: ObservationProfile, codes: list[int], types: tuple[str, ...]
) -> GeneratorConfig:
    """``config`` fitted to the reference agents of type ``codes`` (pooled when several)."""
    changes: dict[str, Any] = {"types": types, "calibrate": False}
    if isinstance(config, Truncate):
        changes["length"] = _categorical(profile.lengths[codes].sum(axis=0), "length")
    elif isinstance(config, Occlusion):
        counts = profile.span_gap_counts[codes].sum(axis=0)
        lengths = profile.span_gap_lengths[codes].sum(axis=0)
        changes["gap_count"] = _categorical(counts.sum(axis=0), "gap_count")
        changes["gap_length"] = (
            _categorical(lengths.sum(axis=0), "gap_length") if lengths.any() else config.gap_length
        )
        changes["gap_count_by_span"] = _span_distributions(
            counts, profile.span_gap_counts.sum(axis=0), "gap_count_by_span", changes["gap_count"]
        )
        changes["gap_length_by_span"] = _span_distributions(
            lengths, profile.span_gap_lengths.sum(axis=0), "gap_length_by_span", changes["gap_length"]
        )
    return dataclasses.replace(config, **changes)


def calibrate_generator(
    config: GeneratorConfig, profile: ObservationProfile, min_tracks: int = MIN_TRACKS
) -> tuple[list[GeneratorConfig], dict[str, Any]]:
    """Replace one ``calibrate = true`` generator by per-type generators fitted to ``profile``."""
    wanted = config.types or OBJECT_TYPES
    fitted_types = [t for t in wanted if profile.tracks[OBJECT_TYPES.index(t)] >= min_tracks]
    out: list[GeneratorConfig] = []
    info: dict[str, Any] = {}
    for type_name in fitted_types:
        code = OBJECT_TYPES.index(type_name)
        out.append(_fitted(config, profile, [code], (type_name,)))
        info[type_name] = int(profile.tracks[code])
    rest = tuple(t for t in wanted if t not in fitted_types)
    if rest:
        out.append(_fitted(config, profile, list(range(profile.tracks.size)), rest))
        info["pooled(" + ",".join(rest) + ")"] = int(profile.tracks.sum())
    return out, info


def calibrate_pipeline(
    pipeline: Pipeline, reference: Dataset, *, min_tracks: int = MIN_TRACKS
) -> tuple[Pipeline, dict[str, Any]]:
    """Fit every ``calibrate = true`` generator of ``pipeline`` to ``reference`` (see the module docstring).

    Returns:
        (the calibrated pipeline, a JSON-able record of the calibration for the manifest).

    Raises:
        ConfigError when the pipeline has nothing to calibrate or the reference cannot be used.
    """
    if not pipeline.needs_calibration:
        raise ConfigError(
            f"pipeline {pipeline.name or '(unnamed)'} has no generator with calibrate = true; "
            "--calibrate-from needs one (e.g. --preset realistic)"
        )
    generators: list[GeneratorConfig] = []
    record: dict[str, Any] = {
        "reference": str(reference.path),
        "reference_manifest_sha256": manifest_sha256(reference.path),
        "min_tracks": min_tracks,
        "generators": [],
    }
    profiles: dict[tuple[str, bool, bool], ObservationProfile] = {}
    for position, config in enumerate(pipeline.generators):
        if not getattr(config, "calibrate", False):
            generators.append(config)
            continue
        key = _population_key(config)
        if key not in profiles:
            profiles[key] = reference_profile(reference, config)
        fitted, info = calibrate_generator(config, profiles[key], min_tracks)
        generators.extend(fitted)
        record["generators"].append(
            {"position": position + 1, "name": config.name, "reference_tracks_per_type": info}
        )
    record["history_steps"] = next(iter(profiles.values())).history_steps
    # Every calibrated generator now holds fitted parameters: the built-in defaults' history is moot.
    return pipeline.replace(generators=tuple(generators), defaults_history_steps=None), record
