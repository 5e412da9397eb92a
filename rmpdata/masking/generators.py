"""The corruption generators, each a vectorised function over a :class:`TrackBatch`'s history grids.

Each function ``(batch, config, stream) -> None`` clears entries of ``batch.valid`` (or adds to
``batch.noise`` / sets ``batch.switch_step``) for the agents ``config`` selects; it never touches the
future, never makes a step observed that was not, and draws all its random numbers from
``hashing`` with the track keys and its ``stream``, so a track's result depends only on (seed,
scenario_id, track_id, generator position and name, step).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rmpdata.arrays import BoolArray, FloatArray, IntArray
from rmpdata.dataset.grid import observed_span
from rmpdata.dataset.schema import OBJECT_TYPES, AgentSet
from rmpdata.masking import hashing
from rmpdata.masking.batch import NOISE_QUANTUM, UNKNOWN_TYPE_CODE, TrackBatch, wrap_heading_quanta
from rmpdata.masking.config import (
    Downsample,
    DropAgent,
    GeneratorConfig,
    IdSwitch,
    Noise,
    Occlusion,
    Pipeline,
    RandomSteps,
    Truncate,
)


def selected_tracks(batch: TrackBatch, config: GeneratorConfig) -> BoolArray:
    """(N,) bool: the tracks ``config.agents`` / ``types`` / ``include_sdc`` select."""
    chosen = AgentSet(config.agents).select(
        batch.is_target, batch.is_scored
    )  # checked when the config was built
    if not config.include_sdc:
        chosen &= ~batch.is_sdc
    if config.types:
        wanted = np.zeros(UNKNOWN_TYPE_CODE + 1, dtype=bool)
        wanted[[OBJECT_TYPES.index(t) for t in config.types]] = True
        chosen &= wanted[batch.type_code]
    return chosen


def kept_current(batch: TrackBatch, config: GeneratorConfig, selected: BoolArray) -> BoolArray:
    """(N,) bool: the ``selected`` (N,) bool tracks whose current step must stay observed."""
    if config.keep_current is None:
        return selected & (batch.is_target | batch.is_scored)
    if config.keep_current:
        return selected.copy()
    return np.zeros_like(selected)


def eligible_steps(batch: TrackBatch, config: GeneratorConfig) -> BoolArray:
    """(N, H) bool: observed history steps of selected tracks that the generator may drop."""
    idx, eligible = eligible_subset(batch, config)
    out = np.zeros_like(batch.valid)
    out[idx] = eligible
    return out


def eligible_subset(batch: TrackBatch, config: GeneratorConfig) -> tuple[IntArray, BoolArray]:
    """The selected tracks and their droppable steps: ((n,) int64 track indices, (n, H) bool).

    Generators work on this subset only, so a generator restricted to one type costs what that type has.
    """
    selected = selected_tracks(batch, config)
    idx = np.flatnonzero(selected)
    eligible = batch.valid[idx]
    keep = kept_current(batch, config, selected)[idx]
    eligible[:, batch.current_step] &= ~keep
    return idx, eligible


def _drop(batch: TrackBatch, idx: IntArray, drop: BoolArray) -> None:
    """Clear ``batch.valid`` of tracks ``idx`` (n,) int64 where ``drop`` (n, H) bool is set."""
    if idx.size:
        batch.valid[idx] &= ~drop


def random_steps(batch: TrackBatch, config: RandomSteps, stream: np.uint64) -> None:
    """Drop each eligible step with probability ``ratio``.

    With ``exact``: exactly ``floor(ratio * n + 0.5)`` of a track's ``n`` eligible steps.
    """
    idx, eligible = eligible_subset(batch, config)
    u = hashing.uniform(batch.keys[idx], stream, hashing.step_counters(batch.history_steps, 0))
    if config.exact:
        count = np.floor(config.ratio * eligible.sum(axis=1) + 0.5).astype(np.int64)
        score = np.where(eligible, u, 2.0)  # ineligible steps sort last
        rank = np.argsort(np.argsort(score, axis=1, kind="stable"), axis=1, kind="stable")
        drop = eligible & (rank < count[:, None])
    else:
        drop = eligible & (u < config.ratio)
    _drop(batch, idx, drop)


def truncate(batch: TrackBatch, config: Truncate, stream: np.uint64) -> None:
    """Late detection: steps before ``current_step - length + 1`` are dropped (``length`` drawn per track)."""
    idx, eligible = eligible_subset(batch, config)
    u = hashing.uniform(batch.keys[idx], stream, hashing.track_counters(1))[:, 0]
    first_kept = batch.history_steps - config.length.sample(u)
    drop = eligible & (np.arange(batch.history_steps)[None, :] < first_kept[:, None])
    _drop(batch, idx, drop)


def _sample_by_span(distributions: tuple, span: IntArray, u: FloatArray) -> IntArray:
    """(n, k) int64 samples of uniforms ``u`` (n, k) float64 by ``distributions[min(span, len - 1)]`` per row.

    ``span`` is the (n,) int64 interior span of each row [steps].
    """
    if len(distributions) == 1:
        return distributions[0].sample(u)
    which = np.minimum(span, len(distributions) - 1)
    out = np.zeros(u.shape, dtype=np.int64)
    for w in np.unique(which):  # loop over span values (<= history), vectorised over tracks
        rows = which == w
        out[rows] = distributions[w].sample(u[rows])
    return out


def occlusion(batch: TrackBatch, config: Occlusion, stream: np.uint64) -> None:
    """Place ``gap_count`` gaps of ``gap_length`` steps inside each selected track's observed history.

    The gaps do not overlap and lie strictly between the first and last observed history step, with at
    least one observed step between two gaps.
    """
    selected = selected_tracks(batch, config)
    max_gaps = config.max_gaps
    if max_gaps == 0 or not selected.any():
        return
    idx = np.flatnonzero(selected)
    keys = batch.keys[idx]
    draws = hashing.uniform(keys, stream, hashing.track_counters(1 + 2 * max_gaps))
    valid = batch.valid[idx]
    first, last, _ = observed_span(valid)
    interior = np.maximum(last - first - 1, 0)
    count = _sample_by_span(config.count_distributions(), interior, draws[:, :1])[:, 0]
    lengths = _sample_by_span(config.length_distributions(), interior, draws[:, 1 : 1 + max_gaps])  # (n, G)
    # Steps needed by the first j+1 gaps: their lengths plus one observed step between neighbours.
    need = np.cumsum(lengths, axis=1) + np.arange(max_gaps)[None, :]
    fits = (need <= interior[:, None]) & (np.arange(max_gaps)[None, :] < count[:, None])
    placed = fits.sum(axis=1)  # fits is a prefix: need grows with j
    if not placed.any():
        return
    total_need = np.where(
        placed > 0, np.take_along_axis(need, np.maximum(placed - 1, 0)[:, None], 1)[:, 0], 0
    )
    slack = interior - total_need
    offset_u = np.where(np.arange(max_gaps)[None, :] < placed[:, None], draws[:, 1 + max_gaps :], 2.0)
    offset_u = np.sort(offset_u, axis=1)
    offsets = np.floor(np.minimum(offset_u, 1.0) * (slack[:, None] + 1)).astype(np.int64)
    offsets = np.minimum(offsets, slack[:, None])
    before = np.cumsum(lengths + 1, axis=1) - (lengths + 1)  # room taken by earlier gaps
    starts = first[:, None] + 1 + offsets + before
    steps = np.arange(batch.history_steps)[None, :]
    drop = np.zeros_like(valid)
    for j in range(max_gaps):  # loop over gap slots (a handful), vectorised over tracks
        on = (placed > j)[:, None]
        drop |= on & (steps >= starts[:, j : j + 1]) & (steps < starts[:, j : j + 1] + lengths[:, j : j + 1])
    batch.valid[idx] = valid & ~drop


def id_switch(batch: TrackBatch, config: IdSwitch, stream: np.uint64) -> None:
    """Pick, with ``probability``, a switch step among a track's observed history steps after its first."""
    idx = np.flatnonzero(selected_tracks(batch, config) & (batch.switch_step < 0))
    draws = hashing.uniform(batch.keys[idx], stream, hashing.track_counters(2))
    observed = batch.valid[idx].sum(axis=1)
    chosen = (draws[:, 0] < config.probability) & (observed >= 2)
    if not chosen.any():
        return
    idx, draws, observed = idx[chosen], draws[chosen], observed[chosen]
    choices = observed - 1
    rank = np.minimum(np.floor(draws[:, 1] * choices).astype(np.int64), choices - 1) + 2
    cumulative = np.cumsum(batch.valid[idx], axis=1)
    batch.switch_step[idx] = np.argmax(cumulative >= rank[:, None], axis=1).astype(np.int32)


def drop_agent(batch: TrackBatch, config: DropAgent, stream: np.uint64) -> None:
    """Miss a selected agent for its whole history with ``probability`` (its current step kept if kept)."""
    idx, eligible = eligible_subset(batch, config)
    dropped = hashing.uniform(batch.keys[idx], stream, hashing.track_counters(1))[:, 0] < config.probability
    _drop(batch, idx, eligible & dropped[:, None])


def downsample(batch: TrackBatch, config: Downsample, stream: np.uint64) -> None:
    """Keep every ``every``-th history step counted back from the current step."""
    idx, eligible = eligible_subset(batch, config)
    off_beat = (batch.current_step - np.arange(batch.history_steps)) % config.every != 0
    _drop(batch, idx, eligible & off_beat[None, :])


#: Pairs of columns that share one Box-Muller draw (per-step draw numbers ``draw``, ``draw + 1``), with
#: the config field of each column's standard deviation.
_NOISE_PAIRS: tuple[tuple[tuple[str, str], tuple[str, str] | None, int], ...] = (
    (("x", "position_std"), ("y", "position_std"), 0),
    (("heading", "heading_std"), ("vx", "velocity_std"), 2),
    (("vy", "velocity_std"), None, 4),
)


def noise(batch: TrackBatch, config: Noise, stream: np.uint64) -> None:
    """Add Gaussian or AR(1)/random-walk noise to the observed history states of selected tracks."""
    selected = selected_tracks(batch, config)
    if not selected.any():
        return
    idx = np.flatnonzero(selected)
    scale_of_type = np.ones(UNKNOWN_TYPE_CODE + 1, dtype=np.float64)
    for type_name, type_scale in config.type_scale:
        scale_of_type[OBJECT_TYPES.index(type_name)] = type_scale
    scale = scale_of_type[batch.type_code[idx]][:, None]
    observed = batch.valid[idx]
    h = batch.history_steps
    rho = config.correlation
    keys = batch.keys[idx]
    for first, second, draw in _NOISE_PAIRS:
        columns = (first, second) if second is not None else (first,)
        stds = [float(getattr(config, std_field)) for _, std_field in columns]
        if not any(stds):
            continue
        pair = hashing.standard_normal_pair(keys, stream, h, draw)
        for (column, _), std, z in zip(columns, stds, pair):
            if std == 0.0:
                continue
            if config.kind == "random_walk":
                # AR(1) over the history; rho = 1 is a pure random walk (per-step increment std).
                innovation = 1.0 if rho >= 1.0 else np.sqrt(1.0 - rho * rho)
                error = np.empty_like(z)
                error[:, 0] = z[:, 0]
                for step in range(1, h):  # loop over steps, vectorised over tracks
                    error[:, step] = rho * error[:, step - 1] + innovation * z[:, step]
            else:
                error = z
            quanta = np.rint(error * (std / NOISE_QUANTUM[column]) * scale).astype(np.int64)
            target = batch.noise_array(column)
            target[idx] += np.where(observed, quanta, 0)
            if column == "heading":  # keep the total within (-pi, pi) so that it can be recovered
                target[idx] = wrap_heading_quanta(target[idx])


#: Generator name -> its function ``(batch, config, stream)``; each takes its own config class
#: (``GENERATORS[name]``), which a dict's value type cannot say, hence ``Any`` for the config.
GENERATOR_FUNCTIONS: dict[str, Callable[[TrackBatch, Any, np.uint64], None]] = {
    RandomSteps.name: random_steps,
    Truncate.name: truncate,
    Occlusion.name: occlusion,
    IdSwitch.name: id_switch,
    DropAgent.name: drop_agent,
    Downsample.name: downsample,
    Noise.name: noise,
}


def apply_pipeline(batch: TrackBatch, pipeline: Pipeline) -> None:
    """Run every generator of ``pipeline`` on ``batch`` in order (in place)."""
    for position, config in enumerate(pipeline.generators):
        GENERATOR_FUNCTIONS[config.name](batch, config, hashing.stream_id(position, config.name))
