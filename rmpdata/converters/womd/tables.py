"""The WOMD converter's tables: decoded scenario columns -> the common schema's tables (Arrow).

:func:`scenario_tables` maps a batch of :class:`~rmpdata.converters.womd.columns.ScenarioColumns` to the
``scenarios``, ``agents``, ``map``, ``signals`` and ``lane_graph`` tables, with numpy and Arrow buffers
(no per-row Python). The mapping decisions are listed in :mod:`rmpdata.converters.womd.convert` and
docs/womd.md.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import AnyArray, BoolArray, IntArray
from rmpdata.converters.womd.columns import (
    FEATURE_KINDS,
    LANE,
    ROAD_EDGE,
    ROAD_LINE,
    STOP_SIGN,
    ScenarioColumns,
    track_keys,
)
from rmpdata.converters.womd.proto import (
    LANE_TYPE_NAMES,
    OBJECT_TYPE_NAMES,
    ROAD_EDGE_TYPE_NAMES,
    ROAD_LINE_TYPE_NAMES,
    subtype_name,
)
from rmpdata.dataset import schema
from rmpdata.geometry import index_within_groups

#: The ``source`` column of the scenarios table (and the converter's name).
SOURCE = "womd"
#: Common-schema object type of each ``Track.ObjectType`` value.
OBJECT_TYPE_MAP: dict[int, str] = {0: "unknown", 1: "vehicle", 2: "pedestrian", 3: "cyclist", 4: "other"}

_SUBTYPE_SPAN = 16  # enum values per feature kind in the subtype table (the largest enum has 9)
_KIND_NAMES = pa.array(
    [FEATURE_KINDS.get(k, "none") for k in range(max(FEATURE_KINDS) + 1)], type=pa.string()
)


def _subtype_table() -> tuple[IntArray, pa.Array]:
    """Names of (feature kind, enum value) at ``base[kind] + value``; null for kinds without a type."""
    enums = {LANE: LANE_TYPE_NAMES, ROAD_LINE: ROAD_LINE_TYPE_NAMES, ROAD_EDGE: ROAD_EDGE_TYPE_NAMES}
    base = np.arange(max(FEATURE_KINDS) + 1, dtype=np.int64) * _SUBTYPE_SPAN
    names: list[str | None] = []
    for kind in range(max(FEATURE_KINDS) + 1):
        lookup = enums.get(kind, {})
        names.extend(subtype_name(lookup[v]) if v in lookup else None for v in range(_SUBTYPE_SPAN))
    return base, pa.array(names, type=pa.string())


_SUBTYPE_CODE_BASE, _SUBTYPE_NAMES = _subtype_table()


def _names(lookup: dict[int, str], codes: IntArray) -> pa.Array:
    """Strings of enum ``codes`` (every code is in ``lookup``)."""
    keys = sorted(lookup)
    table = pa.array([lookup[k] for k in keys], type=pa.string())
    position = np.searchsorted(np.array(keys), codes)
    return table.take(pa.array(position.astype(np.int64)))


def _repeat(values: pa.Array, counts: IntArray) -> pa.Array:
    """``values[i]`` repeated ``counts[i]`` times, in order (rows grouped in runs: a run-end decode)."""
    keep = counts > 0
    if not keep.all():
        values = values.filter(pa.array(keep))
        counts = counts[keep]
    if counts.size == 0:
        return pa.array([], type=values.type)
    ends = pa.array(np.cumsum(counts).astype(np.int32))
    return pc.run_end_decode(pa.RunEndEncodedArray.from_arrays(ends, values))


_NUMPY_OF = {
    pa.float64(): np.float64,
    pa.float32(): np.float32,
    pa.int8(): np.int8,
    pa.int32(): np.int32,
    pa.int64(): np.int64,
}


def _masked(values: AnyArray, valid: BoolArray, dtype: pa.DataType) -> pa.Array:
    """An Arrow array of ``values`` (cast to ``dtype``) with nulls where ``valid`` is False (no copy).

    ``pa.array(values, mask=...)`` costs ~4 us per thousand values; building the buffers is ~10x cheaper.
    """
    if pa.types.is_boolean(dtype):
        data = pa.py_buffer(np.packbits(np.asarray(values, dtype=bool), bitorder="little"))
        if valid.all():
            return pa.Array.from_buffers(dtype, values.size, [None, data])
        bitmap = pa.py_buffer(np.packbits(valid, bitorder="little"))
        return pa.Array.from_buffers(
            dtype, values.size, [bitmap, data], null_count=int(values.size - valid.sum())
        )
    values = np.ascontiguousarray(values, dtype=_NUMPY_OF[dtype])
    if valid.all():
        return pa.Array.from_buffers(dtype, values.size, [None, pa.py_buffer(values)])
    bitmap = np.packbits(valid, bitorder="little")
    return pa.Array.from_buffers(
        dtype,
        values.size,
        [pa.py_buffer(bitmap), pa.py_buffer(values)],
        null_count=int(values.size - valid.sum()),
    )


def scenario_tables(
    columns: ScenarioColumns, *, split: str | None = None, lane_graph: bool = True
) -> tuple[dict[str, pa.Table], list[dict[str, Any]]]:
    """Map decoded scenarios to the ``scenarios``, ``agents``, ``map``, ``signals`` and ``lane_graph`` tables.

    Args:
        columns: the decoded batch (without problems).
        split: the WOMD split recorded in the scenarios table (None: unknown).
        lane_graph: False leaves the lane_graph table empty and ``map.interpolating`` null: the baseline
            ``bench_womd`` measures the lane graph's cost against.

    Returns:
        ``(tables, drops)``; ``drops`` lists map features without geometry.
    """
    c = columns
    num = c.num_scenarios
    scenario_ids = pa.array(c.scenario_id, type=pa.string())
    num_steps = np.diff(c.timestamp_offsets)
    tracks_per = np.diff(c.track_offsets)
    num_tracks = c.track_id.size
    track_scen = np.repeat(np.arange(num), tracks_per)
    track_index = np.arange(num_tracks) - c.track_offsets[:-1][track_scen]
    track_ids = pa.array(c.track_id).cast(pa.string())

    # --- agents --------------------------------------------------------------------------------------
    steps_per_track = num_steps[track_scen]
    step = index_within_groups(steps_per_track)
    st, sp = c.states, c.states_present
    valid = sp["valid"] & (st["valid"] != 0)
    is_sdc = np.zeros(num_tracks, dtype=bool)
    has_sdc = np.flatnonzero(c.sdc_track_index >= 0)
    is_sdc[c.track_offsets[has_sdc] + c.sdc_track_index[has_sdc]] = True
    is_target = np.zeros(num_tracks, dtype=bool)
    difficulty = np.zeros(num_tracks, dtype=np.int8)
    target_rows = c.track_offsets[c.predict_scenario] + c.predict_track_index
    is_target[target_rows] = True
    difficulty[target_rows] = c.predict_difficulty
    is_interest = np.isin(track_keys(track_scen, c.track_id), track_keys(c.interest_scenario, c.interest_id))
    track_object_type = pa.array([OBJECT_TYPE_MAP[int(t)] for t in c.track_type], type=pa.string())
    track_source_type = pa.array([OBJECT_TYPE_NAMES[int(t)] for t in c.track_type], type=pa.string())
    agents = {
        "scenario_id": _repeat(scenario_ids, tracks_per * num_steps),
        "track_id": _repeat(track_ids, steps_per_track),
        "track_index": pa.array(np.repeat(track_index.astype(np.int32), steps_per_track)),
        "step": pa.array(step.astype(np.int32)),
        "valid": pa.array(valid),
    }
    for out, name, dtype in (
        ("x", "x", pa.float64()),
        ("y", "y", pa.float64()),
        ("z", "z", pa.float64()),
        ("heading", "heading", pa.float32()),
        ("vx", "vx", pa.float32()),
        ("vy", "vy", pa.float32()),
        ("length", "length", pa.float32()),
        ("width", "width", pa.float32()),
        ("height", "height", pa.float32()),
    ):
        agents[out] = _masked(st[name], valid & sp[name], dtype)
    agents["object_type"] = _repeat(track_object_type, steps_per_track)
    agents["source_type"] = _repeat(track_source_type, steps_per_track)
    target_steps = np.repeat(is_target, steps_per_track)
    agents["is_sdc"] = pa.array(np.repeat(is_sdc, steps_per_track))
    agents["is_target"] = pa.array(target_steps)
    agents["is_scored"] = pa.array(target_steps)
    agents["is_interest"] = pa.array(np.repeat(is_interest, steps_per_track))
    agents["difficulty"] = _masked(np.repeat(difficulty, steps_per_track), target_steps, pa.int8())

    # --- map -----------------------------------------------------------------------------------------
    num_features = c.feature_id.size
    feat_scen = np.repeat(np.arange(num), np.diff(c.feature_offsets))
    points_per = np.diff(c.point_offsets)
    has_points = points_per > 0
    drops = [
        {
            "scenario_id": c.scenario_id[int(feat_scen[f])],
            "table": "map",
            "polyline_id": str(int(c.feature_id[f])),
            "reason": f"map feature {int(c.feature_id[f])} "
            f"({FEATURE_KINDS.get(int(c.feature_kind[f]), 'no feature_data')}) has no points",
        }
        for f in np.flatnonzero(~has_points)
    ]
    polyline_rank = np.cumsum(has_points) - 1
    scen_first = np.r_[0, np.cumsum(has_points)][c.feature_offsets[:-1]]
    polyline_index = polyline_rank - scen_first[feat_scen] if num_features else polyline_rank
    num_polylines = np.bincount(feat_scen[has_points], minlength=num) if num_features else np.zeros(num, int)
    # Per-row values of a feature by np.repeat (rows are grouped by feature): cheaper than a gather.
    point_index = index_within_groups(points_per)
    # polyline_type and subtype: per feature one take from a small table of (kind, enum value) names.
    row_kind = np.repeat(c.feature_kind, points_per)
    feature_code = _SUBTYPE_CODE_BASE[c.feature_kind] + np.minimum(c.feature_subtype, _SUBTYPE_SPAN - 1)
    # related_ids: the controlled lanes of each stop sign (one point per stop sign), null elsewhere.
    stop_counts = (
        np.bincount(c.stop_lane_feature, minlength=num_features) if num_features else np.zeros(0, np.int64)
    )
    is_stop_row = row_kind == STOP_SIGN
    row_lists = np.where(is_stop_row & (point_index == 0), np.repeat(stop_counts, points_per), 0)
    stop_has_points = np.repeat(has_points, stop_counts)
    related = pa.ListArray.from_arrays(
        pa.array(np.r_[0, np.cumsum(row_lists)].astype(np.int32)),
        pa.array(c.stop_lane_id[stop_has_points]).cast(pa.string()),
        mask=pa.array(~is_stop_row),
    )
    pts, pp = c.points, c.points_present
    feature_strings = pa.array(c.feature_id).cast(pa.string())
    map_columns = {
        "scenario_id": _repeat(
            scenario_ids, np.bincount(feat_scen, weights=points_per, minlength=num).astype(np.int64)
        ),
        "polyline_id": _repeat(feature_strings, points_per),
        "polyline_index": pa.array(np.repeat(polyline_index.astype(np.int32), points_per)),
        "point_index": pa.array(point_index.astype(np.int32)),
        "x": pa.array(pts["x"]),
        "y": pa.array(pts["y"]),
        "z": _masked(pts["z"], pp["z"], pa.float64()),
        "polyline_type": _repeat(_KIND_NAMES.take(pa.array(c.feature_kind)), points_per),
        "subtype": _repeat(_SUBTYPE_NAMES.take(pa.array(feature_code)), points_per),
        "speed_limit_mph": _masked(
            np.repeat(c.speed_limit_mph.astype(np.float32), points_per),
            np.repeat(c.speed_limit_present, points_per),
            pa.float32(),
        ),
        "related_ids": related,
        "interpolating": (
            _masked(np.repeat(c.topology.interpolating, points_per), row_kind == LANE, pa.bool_())
            if lane_graph
            else pa.nulls(int(points_per.sum()), pa.bool_())
        ),
    }
    # x and y are required; an absent coordinate reads as 0.0 (protobuf's default), as in the official API.

    # --- signals -------------------------------------------------------------------------------------
    dms_per = np.diff(c.signal_step_offsets)
    dms_scen = np.repeat(np.arange(num), dms_per)
    dms_step = np.arange(dms_scen.size) - c.signal_step_offsets[:-1][dms_scen]
    state_dms = np.repeat(np.arange(dms_scen.size), np.diff(c.signal_state_offsets))
    signals = {
        "scenario_id": _repeat(scenario_ids, np.diff(c.signal_state_offsets[c.signal_step_offsets])),
        "step": pa.array(dms_step[state_dms].astype(np.int32)),
        "lane_id": pa.array(c.signal_lane).cast(pa.string()),
        "state": _names(dict(enumerate(schema.SIGNAL_STATES)), c.signal_state),
        "stop_x": _masked(c.signal_stop["x"], c.signal_stop_present["x"], pa.float64()),
        "stop_y": _masked(c.signal_stop["y"], c.signal_stop_present["y"], pa.float64()),
        "stop_z": _masked(c.signal_stop["z"], c.signal_stop_present["z"], pa.float64()),
    }

    # --- scenarios -----------------------------------------------------------------------------------
    ts = c.timestamps
    first = ts[c.timestamp_offsets[:-1]] if ts.size else np.zeros(num)
    relative = ts - np.repeat(first, num_steps)
    dt = np.array(
        [
            float(np.median(np.diff(ts[a:b]))) if b - a > 1 else 0.1
            for a, b in zip(c.timestamp_offsets[:-1], c.timestamp_offsets[1:])
        ],
        dtype=np.float64,
    )
    sdc_ids = [
        str(int(c.track_id[c.track_offsets[s] + c.sdc_track_index[s]])) if c.sdc_track_index[s] >= 0 else None
        for s in range(num)
    ]
    scenarios = {
        "scenario_id": scenario_ids,
        "source": pa.array([SOURCE] * num, type=pa.string()),
        "split": pa.array([split] * num, type=pa.string()),
        "city": pa.nulls(num, type=pa.string()),
        "num_steps": pa.array(num_steps.astype(np.int32)),
        "current_step": pa.array(c.current_time_index.astype(np.int32)),
        "dt": pa.array(dt),
        "timestamps_s": pa.ListArray.from_arrays(
            pa.array(c.timestamp_offsets.astype(np.int32)), pa.array(relative)
        ),
        "sdc_track_id": pa.array(sdc_ids, type=pa.string()),
        "num_agents": pa.array(tracks_per.astype(np.int32)),
        "num_polylines": pa.array(num_polylines.astype(np.int32)),
    }
    tables = {
        "scenarios": schema.conform(pa.table(scenarios), "scenarios"),
        "agents": schema.conform(pa.table(agents), "agents"),
        "map": schema.conform(pa.table(map_columns), "map"),
        "signals": schema.conform(pa.table(signals), "signals"),
        "lane_graph": (
            _lane_graph_table(c, scenario_ids, feat_scen, has_points, polyline_index, feature_strings)
            if lane_graph
            else schema.empty_table("lane_graph")
        ),
    }
    return tables, drops


_RELATION_NAMES = pa.array(list(schema.LANE_RELATIONS), type=pa.string())
_CODE = {name: code for code, name in enumerate(schema.LANE_RELATIONS)}
_BOUNDARY_TYPE_NAMES = pa.array(
    [subtype_name(ROAD_LINE_TYPE_NAMES.get(v, "TYPE_UNKNOWN")) for v in range(_SUBTYPE_SPAN)],
    type=pa.string(),
)


def _ordinal_sorted(*keys: IntArray) -> IntArray:
    """Position of each row within its run of equal ``keys`` (rows sorted by the keys)."""
    n = keys[0].size
    new = np.ones(n, dtype=bool)
    if n:
        new[1:] = False
        for key in keys:
            new[1:] |= key[1:] != key[:-1]
    starts = np.flatnonzero(new)
    return np.arange(n) - np.repeat(starts, np.diff(np.r_[starts, n]))


def _ordinal(feature: IntArray, field: IntArray) -> IntArray:
    """Position of each row in its (feature, field) list, rows in file order within a feature."""
    order = np.argsort((feature << 4) | (field & 15), kind="stable")  # one key: field numbers are < 16
    out = np.empty(feature.size, dtype=np.int64)
    out[order] = _ordinal_sorted(feature[order], field[order])
    return out


#: Resolve ids through a dense (scenario, id) table when it has at most this many cells.
_DENSE_LOOKUP_CELLS = 1 << 24


def _resolve(
    feat_scen: IntArray, feature_id: IntArray, keep: BoolArray, scen: IntArray, ids: IntArray
) -> IntArray:
    """Feature index of each (scenario ``scen``, id ``ids``) among the features ``keep``; -1 where none.

    The first feature of an id wins. WOMD ids are small integers, so a dense (scenario, id) table does it
    in two gathers; other ids go through a sort.
    """
    index = np.flatnonzero(keep)[::-1]  # reversed: the first feature of a duplicated id is written last
    if index.size == 0 or ids.size == 0:
        return np.full(ids.size, -1, dtype=np.int64)
    fid, fscen = feature_id[index], feat_scen[index]
    low, high = min(int(fid.min()), int(ids.min())), max(int(fid.max()), int(ids.max()))
    span = high - low + 1
    num_scen = int(max(fscen.max(), scen.max())) + 1
    if 0 < span and num_scen * span <= _DENSE_LOOKUP_CELLS:
        table = np.full(num_scen * span, -1, dtype=np.int64)
        table[fscen * span + (fid - low)] = index
        return table[scen * span + (ids - low)]
    # Sorted (scenario, id) pairs: lexsort the features, then look every query up by binary search.
    order = np.lexsort((-np.arange(index.size), fid, fscen))
    fscen, fid, index = fscen[order], fid[order], index[order]
    lookup = np.full(ids.size, -1, dtype=np.int64)
    for s in np.unique(scen):
        in_scen = slice(*np.searchsorted(fscen, [s, s + 1]))
        rows = np.flatnonzero(scen == s)
        ids_here, features_here = fid[in_scen], index[in_scen]
        at = np.minimum(np.searchsorted(ids_here, ids[rows]), max(ids_here.size - 1, 0))
        if ids_here.size:
            found = ids_here[at] == ids[rows]
            lookup[rows[found]] = features_here[at[found]]
    return lookup


def _lane_graph_table(
    c: ScenarioColumns,
    scenario_ids: pa.Array,
    feat_scen: IntArray,
    has_points: BoolArray,
    polyline_index: IntArray,
    feature_strings: pa.Array,
) -> pa.Table:
    """The ``lane_graph`` rows of the decoded lanes (those with geometry), in the documented order.

    ``feature_strings`` holds the feature ids as strings (as in ``map.polyline_id``), one per feature.
    """
    t = c.topology
    num_links, num_neighbors, num_segments = (
        t.link_feature.size,
        t.neighbor_feature.size,
        t.boundary_feature.size,
    )
    nb_ordinal = _ordinal(t.neighbor_feature, t.neighbor_field)
    lane_level = t.boundary_neighbor < 0
    boundary_code = np.where(
        lane_level,
        np.where(t.boundary_field == 13, _CODE["left_boundary"], _CODE["right_boundary"]),
        np.where(t.boundary_field == 11, _CODE["left_neighbor_boundary"], _CODE["right_neighbor_boundary"]),
    )
    feature = np.concatenate([t.link_feature, t.neighbor_feature, t.boundary_feature])
    code = np.concatenate(
        [
            np.where(t.link_field == 10, _CODE["successor"], _CODE["predecessor"]),
            np.where(t.neighbor_field == 11, _CODE["left_neighbor"], _CODE["right_neighbor"]),
            boundary_code,
        ]
    )
    ordinal = np.concatenate(
        [
            _ordinal_sorted(t.link_feature, t.link_field),
            nb_ordinal,
            _ordinal_sorted(t.boundary_feature, t.boundary_field),
        ]
    )
    other = np.concatenate([t.link_lane, t.neighbor_id, t.boundary_id])
    no_link = np.zeros(num_links, dtype=np.int32)
    self_start = np.concatenate([no_link, t.neighbor_self_start, t.boundary_start])
    self_end = np.concatenate([no_link, t.neighbor_self_end, t.boundary_end])
    other_start = np.concatenate([no_link, t.neighbor_start, np.zeros(num_segments, np.int32)])
    other_end = np.concatenate([no_link, t.neighbor_end, np.zeros(num_segments, np.int32)])
    kind = np.repeat(np.arange(3, dtype=np.int8), [num_links, num_neighbors, num_segments])
    boundary_type = np.concatenate([np.zeros(num_links + num_neighbors, np.int64), t.boundary_type])
    neighbor_ordinal = np.zeros(feature.size, dtype=np.int32)
    if num_segments and num_neighbors:
        at = np.maximum(t.boundary_neighbor, 0)
        neighbor_ordinal[num_links + num_neighbors :] = np.where(lane_level, 0, nb_ordinal[at])
    has_neighbor_ordinal = np.concatenate([np.zeros(num_links + num_neighbors, bool), ~lane_level])

    # Rows of the lanes with geometry, sorted by (feature, relation, ordinal): one stable sort of one key.
    keep = np.flatnonzero(has_points[feature]) if feature.size else np.zeros(0, np.int64)
    key = (feature[keep] << 24) | (code[keep] << 20) | np.minimum(ordinal[keep], (1 << 20) - 1)
    order = keep[np.argsort(key, kind="stable")]
    feature, code, other, kind = feature[order], code[order], other[order], kind[order]
    scen = feat_scen[feature]
    other_feature = _resolve(feat_scen, c.feature_id, has_points, scen, other)
    resolved = other_feature >= 0
    resolved_feature = np.where(resolved, other_feature, 0)
    # Other ids as strings: the feature's string where it resolves, formatted only where it does not; one take.
    unresolved = np.flatnonzero(~resolved)
    string_index = np.where(resolved, other_feature, 0)
    strings = feature_strings
    if unresolved.size:
        string_index[unresolved] = len(feature_strings) + np.arange(unresolved.size)
        strings = pa.concat_arrays([feature_strings, pa.array(other[unresolved]).cast(pa.string())])
    other_strings = strings.take(pa.array(string_index))
    is_link, is_boundary = kind == 0, kind == 2
    columns = {
        "scenario_id": scenario_ids.take(pa.array(scen)),
        "lane_id": feature_strings.take(pa.array(feature)),
        "lane_index": pa.array(polyline_index[feature].astype(np.int32)),
        "relation": _RELATION_NAMES.take(pa.array(code)),
        "ordinal": pa.array(ordinal[order].astype(np.int32)),
        "other_id": other_strings,
        "other_index": _masked(polyline_index[resolved_feature], resolved, pa.int32()),
        "outside_crop": pa.array(~resolved),
        "self_start": _masked(self_start[order], ~is_link, pa.int32()),
        "self_end": _masked(self_end[order], ~is_link, pa.int32()),
        "other_start": _masked(other_start[order], kind == 1, pa.int32()),
        "other_end": _masked(other_end[order], kind == 1, pa.int32()),
        "boundary_type": _BOUNDARY_TYPE_NAMES.take(
            _masked(np.minimum(boundary_type[order], _SUBTYPE_SPAN - 1), is_boundary, pa.int64())
        ),
        "neighbor_ordinal": _masked(neighbor_ordinal[order], has_neighbor_ordinal[order], pa.int32()),
    }
    return schema.conform(pa.table(columns), "lane_graph")
