"""Samples as numpy arrays: one part of a dataset or split -> every sample of it (no torch here).

:func:`build_part_samples` does the work of :mod:`rmpdata.train.data` vectorised over the samples of a
part: sample selection (from the truth), optional on-the-fly corruption with the masking generators,
the agent frame, nearest agents, agent features, map segments and relative motion (from the observed
states only), and the ground-truth targets. The keys and shapes are those of :mod:`rmpdata.train.data`
with a leading sample axis; :func:`rmpdata.train.data.sample_tensors` turns one sample into tensors.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import AnyArray, BoolArray, Float32Array, FloatArray, IntArray, ObjectArray
from rmpdata.dataset import Dataset
from rmpdata.dataset.grid import agent_grid
from rmpdata.dataset.schema import OBJECT_TYPES, POLYLINE_TYPES
from rmpdata.errors import InputError
from rmpdata.features.relative import relative_features
from rmpdata.features.segments import segment_config_for, segment_map
from rmpdata.geometry import wrap_angle
from rmpdata.kinematics import Rederive
from rmpdata.masking import hashing
from rmpdata.masking.config import Pipeline
from rmpdata.masking.split import corrupt_part
from rmpdata.train.config import DataConfig

#: ``velocity_valid``: the step's velocity is known (a re-derived split leaves a lone observed state without
#: one: a zero velocity must not read as a standing agent).
AGENT_FEATURES = ("x", "y", "sin_heading", "cos_heading", "vx", "vy", "ax", "ay", "velocity_valid")
MAP_FEATURES = ("x", "y", "sin_direction", "cos_direction")
RELATIVE_FEATURES = ("dx", "dy", "distance", "sin_orientation", "cos_orientation", "valid")
NUM_OBJECT_TYPES = len(OBJECT_TYPES) + 1  # + unknown code
NUM_POLYLINE_TYPES = len(POLYLINE_TYPES)
#: The agents table columns read (observed ones; ``gt_*`` are added for a split).
_OBSERVED = ("valid", "x", "y", "heading", "vx", "vy", "length", "width")
_TRUTH = ("gt_valid", "gt_x", "gt_y", "gt_vx", "gt_vy")


def agent_feature_size(history_steps: int) -> int:
    """F1: the agent features, object-type one-hot, length, width, valid flag, step one-hot."""
    return len(AGENT_FEATURES) + NUM_OBJECT_TYPES + 2 + 1 + history_steps


def map_feature_size() -> int:
    """F2: the map point features and the polyline-type one-hot."""
    return len(MAP_FEATURES) + NUM_POLYLINE_TYPES


@dataclass(frozen=True)
class DatasetShape:
    """The time layout every scenario of a dataset shares (a model is built for one)."""

    source: str
    num_steps: int
    current_step: int

    @property
    def history_steps(self) -> int:
        """Steps 0..current_step: ``current_step + 1``."""
        return self.current_step + 1

    @property
    def future_steps(self) -> int:
        """Steps after the current one: ``num_steps - current_step - 1``."""
        return self.num_steps - self.current_step - 1


def dataset_shape(dataset: Dataset) -> DatasetShape:
    """The shared (num_steps, current_step) of a dataset; an InputError naming a scenario otherwise."""
    frame = dataset.scenarios.select(["scenario_id", "num_steps", "current_step"]).collect()
    if frame.height == 0:
        raise InputError("the dataset has no scenarios", file=str(dataset.path))
    first = frame.row(0)
    other = frame.filter((frame["num_steps"] != first[1]) | (frame["current_step"] != first[2]))
    if other.height:
        row = other.row(0)
        raise InputError(
            f"the trainer needs one time layout per dataset: {row[1]} steps / current {row[2]} here, "
            f"{first[1]} / {first[2]} in scenario {first[0]}",
            file=str(dataset.path),
            scenario_id=str(row[0]),
        )
    return DatasetShape(dataset.source, int(first[1]), int(first[2]))


def epoch_seed(seed: int, epoch: int) -> int:
    """The masking seed of an epoch: a stable hash of ``(seed, epoch)``."""
    return int(hashing.hash_strings([f"rmpdata.train:{int(seed)}:{int(epoch)}"])[0] >> np.uint64(1))


def _first_rows(column: pa.ChunkedArray, num_tracks: int, num_steps: int) -> pa.Array:
    return column.take(pa.array(np.arange(num_tracks, dtype=np.int64) * num_steps))


def _bool(column: pa.ChunkedArray) -> BoolArray:
    """A boolean column as a (rows,) bool array, null as False."""
    return column.fill_null(False).to_numpy(zero_copy_only=False).astype(bool)


def _selected_tracks(
    agents: pa.Table, num_steps: int, current_step: int, samples: str, training: bool
) -> BoolArray:
    """(N,) bool: the tracks that are samples, from the truth (``gt_valid`` where a split has it)."""
    num_tracks = agents.num_rows // num_steps
    truth = "gt_valid" if "gt_valid" in agents.column_names else "valid"
    valid = _bool(agents.column(truth)).reshape(num_tracks, num_steps)
    observed = _bool(agents.column("valid")).reshape(num_tracks, num_steps)[:, : current_step + 1]
    if samples == "full_future":
        chosen = valid[:, current_step:num_steps].all(axis=1)
    else:
        column = {"targets": "is_target", "scored": "is_scored"}[samples]
        chosen = _bool(_first_rows(agents.column(column), num_tracks, num_steps))
    if truth == "gt_valid":  # an id-switch fragment stands for an agent's past only: never a sample
        gt_ids = _first_rows(agents.column("gt_track_id"), num_tracks, num_steps)
        ids = _first_rows(agents.column("track_id"), num_tracks, num_steps)
        chosen &= _bool(pc.equal(gt_ids, ids))
    if training:
        chosen &= valid[:, current_step + 1 :].any(axis=1)
    else:  # prediction: only agents with something observed (others get none, as the baseline)
        chosen &= observed.any(axis=1)
    return np.asarray(chosen, dtype=bool)


@dataclass
class PartSamples:
    """Every sample of one part, as arrays (S samples; shapes of the module table plus a leading S).

    Attributes:
        scenario_id: (S,) object array of str; track_id: (S,) object array of str (the target's id).
        arrays: name -> array; dtypes differ by name (float32 features, bool masks, int64 codes, float64
            ``origin`` [m] and ``rotation`` [rad]), as the module table lists.
    """

    scenario_id: ObjectArray
    track_id: ObjectArray
    arrays: dict[str, AnyArray]

    @property
    def num_samples(self) -> int:
        """S, the samples of the part (one per selected agent)."""
        return int(self.scenario_id.shape[0])


def _rotate(
    x: FloatArray | Float32Array, y: FloatArray | Float32Array, cos_r: FloatArray, sin_r: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """World vectors into the agent frame (rotation by -r); ``cos_r``/``sin_r`` broadcast against x, y.

    ``x``, ``y``: components of positions [m] or velocities [m/s] (float32 or float64, any shape);
    ``cos_r``, ``sin_r``: float64 of the frame heading. Returns the rotated components, float64, same units.
    """
    return cos_r * x + sin_r * y, -sin_r * x + cos_r * y


def build_part_samples(
    tables: Mapping[str, pa.Table],
    config: DataConfig,
    shape: DatasetShape,
    *,
    pipeline: Pipeline | None = None,
    seed: int = 0,
    training: bool = True,
    where: str = "",
    rederive: Rederive | None = None,
) -> PartSamples:
    """All samples of one part (see the module docstring), vectorised over samples.

    Args:
        tables: the part's ``scenarios``, ``agents`` and (optional) ``map`` tables.
        config: sizes and the sample selection.
        shape: the dataset's time layout.
        pipeline: corrupt the (clean) agents with this masking pipeline first, seeded by ``seed``.
        seed: the masking seed (the same seed and part give the same corruption).
        training: samples need a valid future step (True) or an observed state (False, prediction).
        where: the part's name, for errors.
        rederive: with ``pipeline``, the kinematic columns re-derived from the observed positions (as
            ``rmpdata mask`` does: AV1's derived velocities and headings must not carry dropped steps).
    """
    scenarios, agents = tables["scenarios"], tables["agents"]
    t_all, cur = shape.num_steps, shape.current_step
    hist = cur + 1
    num_tracks = agents.num_rows // t_all
    chosen = _selected_tracks(agents, t_all, cur, config.samples, training or pipeline is not None)
    if pipeline is not None:
        # Sample agents count as predicted agents, so generators keep their current step.
        is_scored = _bool(agents.column("is_scored")).reshape(num_tracks, t_all)
        is_scored |= chosen[:, None]
        agents = agents.set_column(
            agents.schema.get_field_index("is_scored"), "is_scored", pa.array(is_scored.ravel())
        )
        corrupted, _ = corrupt_part(
            {"scenarios": scenarios, "agents": agents}, pipeline, seed, where=where, rederive=rederive
        )
        agents = corrupted["agents"]
        # Id-switch fragments are appended after each scenario's tracks: selection is recomputed on
        # the corrupted table (the truth decides, so the same agents are samples).
        chosen = _selected_tracks(agents, t_all, cur, config.samples, training=True)
    truth_cols = _TRUTH if "gt_valid" in agents.column_names else None
    grid = agent_grid(agents, list(_OBSERVED) + (list(truth_cols) if truth_cols else []), t_all)
    g = grid.columns
    num_tracks = grid.num_tracks
    scenario_ids = scenarios.column("scenario_id").to_pylist()
    order = {sid: i for i, sid in enumerate(scenario_ids)}
    # grid scenario codes follow first appearance, which is the scenarios order (row-order contract)
    track_scenario = np.array([order[s] for s in grid.scenario_ids], dtype=np.int64)[grid.track_scenario]
    dt_by_scenario = scenarios.column("dt").to_numpy(zero_copy_only=False).astype(np.float64)

    obs_valid = g["valid"][:, :hist] & np.isfinite(g["x"][:, :hist]) & np.isfinite(g["y"][:, :hist])
    has_ref = np.asarray(obs_valid.any(axis=1))  # an array, not a scalar, for the type checker
    ref_step = np.where(has_ref, hist - 1 - np.argmax(obs_valid[:, ::-1], axis=1), 0)
    tr = np.arange(num_tracks)
    ref_xy = np.stack([g["x"][tr, ref_step], g["y"][tr, ref_step]], axis=1)
    ref_xy = np.where(has_ref[:, None], ref_xy, np.nan)
    heading = wrap_angle(g["heading"][tr, ref_step])
    vel_dir = np.arctan2(g["vy"][tr, ref_step], g["vx"][tr, ref_step])
    ref_heading = np.where(np.isfinite(heading), heading, np.where(np.isfinite(vel_dir), vel_dir, 0.0))

    rows = np.flatnonzero(chosen)
    num_samples = rows.size
    sample_scenario = track_scenario[rows]
    sample_valid = has_ref[rows]
    origin = np.where(sample_valid[:, None], ref_xy[rows], 0.0)
    rotation = np.where(sample_valid, ref_heading[rows], 0.0)
    cos_r, sin_r = np.cos(rotation), np.sin(rotation)

    # Neighbours: the nearest other agents of the scenario, by last observed position.
    offsets = grid.track_offsets
    counts = np.diff(offsets)
    code_of_grid = np.array([order[s] for s in grid.scenario_ids], dtype=np.int64)
    starts = np.zeros(len(scenario_ids), dtype=np.int64)
    sizes = np.zeros(len(scenario_ids), dtype=np.int64)
    starts[code_of_grid] = offsets[:-1]
    sizes[code_of_grid] = counts
    widest = int(sizes.max()) if sizes.size else 0
    neighbours = max(0, config.num_agents - 1)
    if num_samples and widest and neighbours:
        cand = starts[sample_scenario][:, None] + np.arange(widest)[None, :]
        inside = np.arange(widest)[None, :] < sizes[sample_scenario][:, None]
        cand = np.where(inside, cand, 0)
        distance = np.hypot(*(ref_xy[cand] - ref_xy[rows][:, None, :]).transpose(2, 0, 1))
        usable = inside & has_ref[cand] & (cand != rows[:, None]) & (distance <= config.neighbour_radius_m)
        distance = np.where(usable, distance, np.inf)
        pick = np.argsort(distance, axis=1, kind="stable")[:, :neighbours]
        picked = np.take_along_axis(cand, pick, axis=1)
        picked_ok = np.isfinite(np.take_along_axis(distance, pick, axis=1))
    else:
        picked = np.zeros((num_samples, 0), dtype=np.int64)
        picked_ok = np.zeros((num_samples, 0), dtype=bool)
    agent_rows = np.concatenate([rows[:, None], picked], axis=1)  # (S, A)
    agent_ok = np.concatenate([sample_valid[:, None], picked_ok], axis=1)
    # Compact: the real agents first (they already are: picks are sorted by distance, inf last).
    num_agents = agent_ok.sum(axis=1)

    cr, sr = cos_r[:, None, None], sin_r[:, None, None]
    ox, oy = origin[:, 0, None, None], origin[:, 1, None, None]

    def positions(xname: str, yname: str, steps: slice) -> tuple[FloatArray, FloatArray]:
        px, py = _rotate(g[xname][agent_rows, steps] - ox, g[yname][agent_rows, steps] - oy, cr, sr)
        return px, py

    step_valid = obs_valid[agent_rows] & agent_ok[:, :, None]
    px, py = positions("x", "y", slice(0, hist))
    vx, vy = _rotate(g["vx"][agent_rows, :hist], g["vy"][agent_rows, :hist], cr, sr)
    vel_ok = step_valid & np.isfinite(vx) & np.isfinite(vy)
    vx, vy = np.where(vel_ok, vx, 0.0), np.where(vel_ok, vy, 0.0)
    h = wrap_angle(g["heading"][agent_rows, :hist] - rotation[:, None, None])
    h_ok = step_valid & np.isfinite(h)
    dt = dt_by_scenario[sample_scenario][:, None, None]
    accel_ok = vel_ok[..., 1:] & vel_ok[..., :-1]
    ax = np.concatenate([np.zeros_like(vx[..., :1]), np.where(accel_ok, np.diff(vx, axis=-1) / dt, 0.0)], -1)
    ay = np.concatenate([np.zeros_like(vy[..., :1]), np.where(accel_ok, np.diff(vy, axis=-1) / dt, 0.0)], -1)
    agent_numeric = np.stack(
        [
            np.where(step_valid, px, 0.0),
            np.where(step_valid, py, 0.0),
            np.where(h_ok, np.sin(h), 0.0),
            np.where(h_ok, np.cos(h), 0.0),
            vx,
            vy,
            ax,
            ay,
            vel_ok,
        ],
        axis=-1,
    ).astype(np.float32)
    last = np.where(obs_valid.any(axis=1), hist - 1 - np.argmax(obs_valid[:, ::-1], axis=1), 0)[agent_rows]
    agent_position = np.stack(
        [
            np.take_along_axis(px, last[..., None], -1)[..., 0],
            np.take_along_axis(py, last[..., None], -1)[..., 0],
        ],
        axis=-1,
    )
    agent_position = np.where(agent_ok[..., None], np.nan_to_num(agent_position), 0.0).astype(np.float32)
    type_codes = pc.index_in(
        _first_rows(agents.column("object_type"), num_tracks, t_all), value_set=pa.array(OBJECT_TYPES)
    )
    type_code = type_codes.fill_null(len(OBJECT_TYPES)).to_numpy(zero_copy_only=False).astype(np.int64)
    size_step = ref_step[agent_rows]
    size = np.stack(
        [g["length"][agent_rows, size_step], g["width"][agent_rows, size_step]], axis=-1
    )  # (S, A, 2)
    size = np.where(agent_ok[..., None] & np.isfinite(size), size, 0.0).astype(np.float32)

    # Ground truth: recovery targets (every agent's history) and the target's future.
    tx, ty, tvx, tvy, tvalid = (
        ("gt_x", "gt_y", "gt_vx", "gt_vy", "gt_valid") if truth_cols else _OBSERVED_TRUTH
    )
    gx, gy = positions(tx, ty, slice(0, hist))
    gvx, gvy = _rotate(g[tvx][agent_rows, :hist], g[tvy][agent_rows, :hist], cr, sr)
    history_valid = g[tvalid][agent_rows, :hist] & agent_ok[:, :, None] & np.isfinite(gx) & np.isfinite(gy)
    history = np.stack([gx, gy, np.nan_to_num(gvx), np.nan_to_num(gvy)], axis=-1)
    history = np.where(history_valid[..., None], history, 0.0).astype(np.float32)
    fx, fy = _rotate(
        g[tx][rows, hist:] - origin[:, 0, None],
        g[ty][rows, hist:] - origin[:, 1, None],
        cos_r[:, None],
        sin_r[:, None],
    )
    future_valid = g[tvalid][rows, hist:] & np.isfinite(fx) & np.isfinite(fy) & sample_valid[:, None]
    future = np.where(future_valid[..., None], np.stack([fx, fy], axis=-1), 0.0).astype(np.float32)

    arrays: dict[str, AnyArray] = {
        "agent_numeric": agent_numeric,
        "agent_step_valid": step_valid,
        "agent_type": type_code[agent_rows],
        "agent_size": size,
        "agent_position": agent_position,
        "num_agents": num_agents,
        "history": history,
        "history_valid": history_valid,
        "future": future,
        "future_valid": future_valid,
        "sample_valid": sample_valid,
        "origin": origin,
        "rotation": rotation,
    }
    arrays.update(
        _map_arrays(
            tables.get("map"),
            scenario_ids,
            shape.source,
            config,
            g,
            rows,
            hist,
            sample_scenario,
            origin,
            rotation,
        )
    )
    track_ids = np.asarray(
        _first_rows(agents.column("track_id"), num_tracks, t_all).take(pa.array(rows)).to_pylist(),
        dtype=object,
    )
    return PartSamples(
        scenario_id=np.asarray(scenario_ids, dtype=object)[sample_scenario], track_id=track_ids, arrays=arrays
    )


#: A clean dataset is its own truth.
_OBSERVED_TRUTH = ("x", "y", "vx", "vy", "valid")


def _map_arrays(
    map_table: pa.Table | None,
    scenario_ids: Sequence[str],
    source: str,
    config: DataConfig,
    g: Mapping[str, AnyArray],
    rows: IntArray,
    hist: int,
    sample_scenario: IntArray,
    origin: FloatArray,
    rotation: FloatArray,
) -> dict[str, AnyArray]:
    """Map segments and the relative-motion tensor of every sample (observed target states only).

    Args: ``g`` the agent grid's columns, (N, T) each, of mixed dtypes; ``rows`` (S,) int64 grid row of each
    sample's target; ``hist`` history steps; ``sample_scenario`` (S,) int64 scenario of each sample;
    ``origin`` (S, 2) float64 [m] and ``rotation`` (S,) float64 [rad] of each sample's frame. Returns the map
    arrays of the module table by name (float32 points [m], bool masks, int64 types and counts).
    """
    num_samples = rows.size
    segments = None
    if map_table is not None and map_table.num_rows and config.num_segments:
        segments = segment_map(map_table, segment_config_for(source), scenario_ids=tuple(scenario_ids))
    points_per_segment = segment_config_for(source).max_points  # one P for every sample of a source
    if segments is None or len(segments) == 0 or num_samples == 0:
        return {
            "map_points": np.zeros((num_samples, 0, points_per_segment, len(MAP_FEATURES)), np.float32),
            "map_point_valid": np.zeros((num_samples, 0, points_per_segment), bool),
            "map_type": np.zeros((num_samples, 0), np.int64),
            "map_position": np.zeros((num_samples, 0, 2), np.float32),
            "relative": np.zeros((num_samples, 0, hist, len(RELATIVE_FEATURES)), np.float32),
            "num_segments": np.zeros(num_samples, np.int64),
        }
    ranges = np.stack(
        [segments.scenario_offsets[sample_scenario], segments.scenario_offsets[sample_scenario + 1]], axis=1
    )
    positions = np.stack([g["x"][rows, :hist], g["y"][rows, :hist]], axis=-1).astype(np.float64)
    raw = relative_features(
        positions,
        g["heading"][rows, :hist].astype(np.float64),
        g["valid"][rows, :hist].astype(bool),
        segments.centre,
        segments.direction,
        segments.has_direction,
        config.num_segments,
        ranges,
    )
    exists = raw["exists"]  # (S, K)
    seg = np.maximum(raw["segment"], 0)
    points, point_valid = segments.padded_points()
    cos_r, sin_r = np.cos(rotation)[:, None, None], np.sin(rotation)[:, None, None]
    pts = points[seg]  # (S, K, P, 2)
    px, py = _rotate(
        pts[..., 0] - origin[:, 0, None, None], pts[..., 1] - origin[:, 1, None, None], cos_r, sin_r
    )
    pvalid = point_valid[seg] & exists[..., None]
    # Point direction: towards the next point (the last point repeats its predecessor's).
    dx = np.diff(px, axis=-1, append=px[..., -1:])
    dy = np.diff(py, axis=-1, append=py[..., -1:])
    has_next = np.concatenate([pvalid[..., 1:], np.zeros_like(pvalid[..., :1])], axis=-1) & pvalid
    dx = np.where(has_next, dx, np.nan)
    dy = np.where(has_next, dy, np.nan)
    # carry the previous edge to points without a next one
    prev_dx = np.concatenate([np.full_like(dx[..., :1], np.nan), dx[..., :-1]], axis=-1)
    prev_dy = np.concatenate([np.full_like(dy[..., :1], np.nan), dy[..., :-1]], axis=-1)
    dx, dy = np.where(np.isnan(dx), prev_dx, dx), np.where(np.isnan(dy), prev_dy, dy)
    norm = np.hypot(dx, dy)
    ok = pvalid & np.isfinite(norm) & (norm > 1e-6)
    safe = np.where(ok, norm, 1.0)
    map_points = np.stack(
        [
            np.where(pvalid, px, 0.0),
            np.where(pvalid, py, 0.0),
            np.where(ok, dy / safe, 0.0),
            np.where(ok, dx / safe, 0.0),
        ],
        axis=-1,
    ).astype(np.float32)
    centre = segments.centre[seg]
    cx, cy = _rotate(
        centre[..., 0] - origin[:, 0, None], centre[..., 1] - origin[:, 1, None], cos_r[..., 0], sin_r[..., 0]
    )
    map_position = np.where(exists[..., None], np.stack([cx, cy], axis=-1), 0.0).astype(np.float32)
    step_valid = raw["step_valid"][:, None, :] & exists[..., None]
    orient = np.nan_to_num(raw["rel_orientation"])
    has_orient = step_valid & np.isfinite(raw["rel_orientation"])
    relative = np.stack(
        [
            np.nan_to_num(raw["dx"]),
            np.nan_to_num(raw["dy"]),
            np.nan_to_num(raw["distance"]),
            np.where(has_orient, np.sin(orient), 0.0),
            np.where(has_orient, np.cos(orient), 0.0),
            step_valid.astype(np.float32),
        ],
        axis=-1,
    )
    relative = np.where(step_valid[..., None], relative, 0.0).astype(np.float32)
    return {
        "map_points": map_points,
        "map_point_valid": pvalid,
        "map_type": np.where(exists, segments.type_code[seg], 0).astype(np.int64),
        "map_position": map_position,
        "relative": relative,
        "num_segments": exists.sum(axis=1).astype(np.int64),
    }
