"""Realised figures of a split: how much of the truth stays observed, by agent group; gaps; switches; noise.

Per part the figures are integer counts and float sums (so adding parts in order gives the same
totals for any worker count); :func:`summarise` turns the totals into fractions for the manifest.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from rmpdata.dataset.grid import interior_gaps, observed_span
from rmpdata.dataset.schema import OBJECT_TYPES, AgentSet
from rmpdata.masking.batch import NOISE_QUANTUM, TrackBatch
from rmpdata.masking.split_rows import SplitLayout

_COUNTS: tuple[str, ...] = (
    "tracks",
    "history_steps",
    "observed_steps",
    "unobserved_tracks",
    "late_tracks",
    "gaps",
    "gap_steps",
)


def part_figures(batch: TrackBatch, layout: SplitLayout) -> dict[str, Any]:
    """Counts for one batch: per group and per object type, plus switches and noise sums."""
    truth = batch.truth_valid
    observed = layout.kept_valid & truth
    truth_steps = truth.sum(axis=1)
    observed_steps = observed.sum(axis=1)
    has_truth = truth_steps > 0
    gap_count, gap_rows, gap_lengths = interior_gaps(observed)
    gap_steps = np.bincount(gap_rows, weights=gap_lengths, minlength=batch.num_tracks).astype(np.int64)
    truth_first = observed_span(truth)[0]
    obs_first = observed_span(observed)[0]
    per_track = {
        "tracks": has_truth,
        "history_steps": truth_steps,
        "observed_steps": observed_steps,
        "unobserved_tracks": has_truth & (observed_steps == 0),
        "late_tracks": (obs_first > truth_first) & (observed_steps > 0),
        "gaps": gap_count,
        "gap_steps": gap_steps,
    }
    masks = {s.value: s.select(batch.is_target, batch.is_scored) for s in AgentSet}
    groups = {g: {k: int(np.sum(v[m])) for k, v in per_track.items()} for g, m in masks.items()}
    by_type: dict[str, dict[str, int]] = {}
    for code in np.unique(batch.type_code):
        m = batch.type_code == code
        name = OBJECT_TYPES[code] if code < len(OBJECT_TYPES) else "unknown_label"
        by_type[name] = {k: int(np.sum(v[m])) for k, v in per_track.items()}
    noise: dict[str, dict[str, float]] = {}
    for column, q in batch.noise.items():
        on = observed & (q != 0)
        error = q[on] * NOISE_QUANTUM[column]
        # np.sum (pairwise, no BLAS): the same sum on every machine and thread count.
        noise[column] = {"rows": int(on.sum()), "sum_sq": float(np.sum(error * error))}
    return {
        "groups": groups,
        "types": by_type,
        "switches": int(layout.fragment_tracks.size),
        "fragment_steps": int(layout.fragment_valid.sum()),
        "noise": noise,
    }


def _add(total: dict[str, Any], part: Mapping[str, Any]) -> None:
    for key, value in part.items():
        if isinstance(value, Mapping):
            _add(total.setdefault(key, {}), value)
        else:
            total[key] = total.get(key, 0) + value


def add_figures(parts: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Sum per-part (or per-batch) figures, in the given order."""
    total: dict[str, Any] = {}
    for part in parts:
        _add(total, part)
    return total


def _describe_counts(counts: Mapping[str, int]) -> dict[str, Any]:
    out: dict[str, Any] = dict(counts)
    steps = counts.get("history_steps", 0)
    tracks = counts.get("tracks", 0)
    out["observed_fraction"] = counts.get("observed_steps", 0) / steps if steps else None
    out["mean_gaps_per_track"] = counts.get("gaps", 0) / tracks if tracks else None
    out["mean_gap_length"] = counts.get("gap_steps", 0) / counts["gaps"] if counts.get("gaps") else None
    return out


def summarise(total: Mapping[str, Any]) -> dict[str, Any]:
    """Fractions from summed figures.

    The observed fraction of the true history per group and type, gaps per track and their mean length,
    switches, and the RMS of the noise per column.
    """
    return {
        "observed_fraction": {
            g: _describe_counts(c)["observed_fraction"] for g, c in total.get("groups", {}).items()
        },
        "groups": {g: _describe_counts(c) for g, c in total.get("groups", {}).items()},
        "types": {t: _describe_counts(c) for t, c in sorted(total.get("types", {}).items())},
        "switches": int(total.get("switches", 0)),
        "fragment_steps": int(total.get("fragment_steps", 0)),
        "noise_rms": {
            col: (float(np.sqrt(v["sum_sq"] / v["rows"])) if v.get("rows") else 0.0)
            for col, v in sorted(total.get("noise", {}).items())
        },
    }
