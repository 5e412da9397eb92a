"""The Python side of the compiled WOMD decoder (``rmpdata.converters.womd._fast``, built from ``_fast.c``).

The extension decodes the wire bytes of a batch straight into preallocated numpy arrays, in two passes
(``count``, then ``fill``). It handles well-formed batches only; its arrays then go through the same
consistency rules and assembly as the numpy decoder's (:func:`rmpdata.converters.womd.columns.assemble`).
A batch that is malformed, or breaks one of the rules, is declined (None) and goes to the numpy decoder,
which finds and names the precise problem.
"""

from __future__ import annotations

import numpy as np

from rmpdata.arrays import AnyArray
from rmpdata.converters.womd.columns import (
    Problems,
    RawScenarios,
    ScenarioColumns,
    as_int32,
    as_int64,
    assemble,
    topology_from_rows,
)
from rmpdata.extensions import load_extension

#: The output layout this module expects of the compiled extension (``LAYOUT_VERSION`` in womd/_fast.c).
LAYOUT = 2
#: The extension's module name (and the name :mod:`rmpdata.extensions` switches it by).
NAME = "rmpdata.converters.womd._fast"
#: The compiled extension, or None when it is not built (or stale).
EXTENSION = load_extension(NAME, LAYOUT)

# Columns of the extension's per-scenario, per-track and per-feature outputs (see womd/_fast.c).
_SC_ID_OFF, _SC_ID_LEN, _SC_ID_HAS, _SC_CURRENT, _SC_SDC, _SC_SDC_HAS = range(6)
_SC_N_TS, _SC_N_TRACKS, _SC_N_PREDICT, _SC_N_INTEREST, _SC_N_FEATURES, _SC_N_DMS = range(6, 12)
_FE_ID, _FE_KIND, _FE_SUBTYPE, _FE_N_POINTS, _FE_N_STOP_LANES, _FE_INTERPOLATING = range(6)
_STATE_FIELDS = ("x", "y", "z", "length", "width", "height", "heading", "vx", "vy", "valid")
_XYZ = ("x", "y", "z")


def _output_layout(num: int, counts: tuple[int, ...]) -> list[tuple[tuple[int, ...], type]]:
    """Shapes and dtypes of the extension's outputs, in the order ``_womd_fast.fill`` takes them."""
    num_ts, num_tracks, num_states, num_q, num_i, num_features, num_points, num_l, num_d, num_g = counts[:10]
    num_links, num_neighbors, num_segments = counts[10:]
    f8, f4, u8, i8 = np.float64, np.float32, np.uint64, np.int64
    return [
        ((num, 12), i8),  # per scenario: see _SC_*
        ((num_ts,), f8),
        ((num_tracks, 3), u8),  # id, type, number of states
        *[((num_states,), f8)] * 3,  # x y z
        *[((num_states,), f4)] * 6,  # length width height heading vx vy
        ((num_states,), u8),  # valid
        ((10, num_states), np.bool_),  # presence of the ten ObjectState fields
        ((num_q, 2), u8),  # track_index, difficulty
        ((num_i,), u8),
        ((num_features, 6), u8),  # see _FE_*
        ((num_features,), f8),  # speed limit
        ((num_features,), np.bool_),
        *[((num_points,), f8)] * 3,
        ((3, num_points), np.bool_),
        ((num_l,), u8),
        ((num_d,), i8),  # lane states per dynamic map state
        ((num_g,), u8),  # lane
        ((num_g,), u8),  # state
        *[((num_g,), f8)] * 3,  # stop point
        ((3, num_g), np.bool_),
        ((num_links, 3), u8),  # feature, field, lane id
        ((num_neighbors, 7), u8),  # feature, field, id, self start/end, neighbour start/end
        ((num_segments, 7), u8),  # feature, field, neighbour row, lane start/end, boundary id, type
    ]


_ALIGN = 64


def fast_outputs(num: int, counts: tuple[int, ...]) -> tuple[AnyArray, ...]:
    """The extension's output arrays for ``num`` records with element ``counts`` (see ``womd/_fast.c``).

    Uninitialised (the extension writes every element); all of them views of one allocation, which
    numpy backs with huge pages where the system allows: a batch's ~30 MB of outputs then costs a few
    hundred page faults instead of several thousand (each costs ~1 us here).

    Args:
        num: the number of records of the batch.
        counts: the element counts ``_fast.count`` returned for them.

    Returns:
        The output arrays, in the order ``_fast.fill`` takes them.
    """
    layout = _output_layout(num, counts)
    sizes = [int(np.prod(shape)) * np.dtype(dtype).itemsize for shape, dtype in layout]
    padded = [-(-n // _ALIGN) * _ALIGN for n in sizes]
    arena = np.empty(max(_ALIGN, sum(padded)), dtype=np.uint8)
    starts = np.cumsum([0, *padded[:-1]]).tolist()
    return tuple(
        arena[o : o + n].view(dtype).reshape(shape) for o, n, (shape, dtype) in zip(starts, sizes, layout)
    )


def decode_fast(records: list[bytes]) -> ScenarioColumns | None:
    """The batch through the compiled extension; None when it is malformed or breaks a consistency rule.

    The extension must be built (:data:`EXTENSION` not None). A batch is accepted exactly when the numpy
    decoder would find no problem in it: the rules are the same code (:func:`columns.assemble`).

    Args:
        records: the serialized ``Scenario`` messages of the batch.

    Returns:
        The batch's columns (no problems), or None: decode it with the numpy decoder.
    """
    assert EXTENSION is not None, "the compiled WOMD decoder is not built"
    counts = EXTENSION.count(records)
    if counts is None:
        return None
    outputs = fast_outputs(len(records), counts)
    (scen, timestamps, track, *rest) = outputs
    state_cols, state_present, pred, interest, feat, speed, speed_has = rest[:10], *rest[10:16]
    point_cols, point_present, stop_lane, dms, g_lane, g_state = rest[16:19], *rest[19:24]
    stop_cols, stop_present = rest[24:27], rest[27]
    links, neighbors, segments = rest[28:31]
    if EXTENSION.fill(records, counts, outputs) != 0:
        return None

    scenario_id = []
    for i, record in enumerate(records):
        if not scen[i, _SC_ID_HAS]:
            return None  # "no scenario_id"
        begin = int(scen[i, _SC_ID_OFF])
        try:
            scenario_id.append(bytes(record[begin : begin + int(scen[i, _SC_ID_LEN])]).decode("utf-8"))
        except UnicodeDecodeError:
            return None

    sdc_present = scen[:, _SC_SDC_HAS] != 0
    raw = RawScenarios(
        scenario_id=scenario_id,
        timestamps=timestamps,
        steps=scen[:, _SC_N_TS],
        current=as_int32(scen[:, _SC_CURRENT]),
        sdc=np.where(sdc_present, as_int32(scen[:, _SC_SDC]), -1).astype(np.int32),
        sdc_present=sdc_present,
        tracks=scen[:, _SC_N_TRACKS],
        track_id=as_int32(track[:, 0]).astype(np.int64),
        track_type=as_int64(np.ascontiguousarray(track[:, 1])),
        track_states=track[:, 2].astype(np.int64),
        states=dict(zip(_STATE_FIELDS, state_cols)),
        states_present=dict(zip(_STATE_FIELDS, state_present)),
        predictions=scen[:, _SC_N_PREDICT],
        predict_index=as_int32(pred[:, 0]),
        difficulty=as_int64(np.ascontiguousarray(pred[:, 1])),
        interests=scen[:, _SC_N_INTEREST],
        interest_id=as_int32(interest).astype(np.int64),
        features=scen[:, _SC_N_FEATURES],
        feature_id=as_int64(np.ascontiguousarray(feat[:, _FE_ID])),
        feature_kind=feat[:, _FE_KIND].astype(np.int64),
        subtype=as_int64(np.ascontiguousarray(feat[:, _FE_SUBTYPE])),
        speed_limit=speed,
        speed_present=speed_has,
        feature_points=feat[:, _FE_N_POINTS].astype(np.int64),
        points=dict(zip(_XYZ, point_cols)),
        points_present=dict(zip(_XYZ, point_present)),
        stop_lane_feature=np.repeat(np.arange(len(feat)), feat[:, _FE_N_STOP_LANES].astype(np.int64)),
        stop_lane_id=as_int64(stop_lane),
        dynamic_states=scen[:, _SC_N_DMS],
        lane_states=dms,
        signal_lane=as_int64(g_lane),
        signal_state=as_int64(g_state),
        signal_stop=dict(zip(_XYZ, stop_cols)),
        signal_stop_present=dict(zip(_XYZ, stop_present)),
        topology=topology_from_rows(feat[:, _FE_INTERPOLATING] != 0, links, neighbors, segments),
    )
    columns = assemble(raw, Problems())
    return None if columns.problems else columns
