"""The predictions table: one row per (scenario, track, mode), read and validated into dense arrays.

Parquet columns (``PREDICTIONS_SCHEMA``):

==============  =================  ===========================================================
scenario_id     string             the dataset's scenario id
track_id        string             the dataset's track id (WOMD object id as a string)
mode            int32              0, 1, ...: submission order (Waymo takes the first K in it)
probability     float64, nullable  probability (Argoverse) or raw confidence (Waymo); alias
                                   ``confidence``; may be absent for Waymo (0) and AV1 (no p-metrics)
x, y            list<float64>      predicted centres, world frame, metres, one per future point
==============  =================  ===========================================================

Instead of ``x``/``y`` a table may carry ``trajectory``: list<float64> with the points interleaved
(x0, y0, x1, y1, ...). Points start one step after the current step: Waymo 16 points at 2 Hz (steps
15, 20, ..., 90) or 80 at 10 Hz (steps 11..90, subsampled), AV2 60 (steps 50..109), AV1 30 (20..49).

Structural errors are :class:`rmpdata.errors.InputError` naming the file, scenario and track: a
missing column, null ids, a duplicate mode, ``x``/``y`` of different lengths, rows of one track with
different point counts, NaN or infinite coordinates or probabilities. Metric-specific checks (points,
probability sums, number of modes, coverage of the target tracks) live in :mod:`rmpdata.metrics.evaluate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rmpdata.arrays import AnyArray, BoolArray, FloatArray, IntArray, ObjectArray
from rmpdata.dataset import atomic_write_bytes, read_parquet
from rmpdata.errors import InputError

PREDICTIONS_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("track_id", pa.string(), nullable=False),
        pa.field("mode", pa.int32(), nullable=False),
        pa.field("probability", pa.float64()),
        pa.field("x", pa.list_(pa.float64()), nullable=False),
        pa.field("y", pa.list_(pa.float64()), nullable=False),
    ],
    metadata={"rmpdata.table": "predictions"},
)

PROBABILITY_ALIASES = ("probability", "confidence")


@dataclass(frozen=True)
class PredictionSet:
    """Predictions as dense arrays, one entry per (scenario, track), sorted by (scenario_id, track_id).

    Attributes:
        scenario_id: (A,) object array of str; track_id: (A,) object array of str.
        xy: (A, M, T, 2) float64 predicted points, modes in submission (``mode``) order, NaN padding.
        probability: (A, M) float64 probability or confidence; NaN padding (and NaN everywhere when
            ``has_probability`` is False).
        mode_valid: (A, M) bool, True for submitted modes (they come first).
        has_probability: whether the table carried probabilities.
        source: the file (or ``"<table>"``) it came from, for error messages.
    """

    scenario_id: ObjectArray
    track_id: ObjectArray
    xy: FloatArray
    probability: FloatArray
    mode_valid: BoolArray
    has_probability: bool
    source: str = "<table>"

    @property
    def num_tracks(self) -> int:
        """A, the predicted tracks."""
        return int(self.scenario_id.shape[0])

    @property
    def num_points(self) -> int:
        """T, the predicted points per mode."""
        return int(self.xy.shape[2])

    @property
    def num_modes(self) -> IntArray:
        """(A,) number of submitted modes per track."""
        return self.mode_valid.sum(axis=1)

    def scenario_starts(self) -> IntArray:
        """(S,) int64 index of the first track of each scenario (tracks are grouped by scenario)."""
        sid = self.scenario_id
        return np.flatnonzero(np.concatenate(([True], sid[1:] != sid[:-1])))

    def keys(self) -> pl.DataFrame:
        """``scenario_id, track_id, pred_row`` for joins with ground truth."""
        return pl.DataFrame(
            {
                "scenario_id": pl.Series(self.scenario_id.tolist(), dtype=pl.String),
                "track_id": pl.Series(self.track_id.tolist(), dtype=pl.String),
                "pred_row": np.arange(self.num_tracks, dtype=np.int64),
            }
        )

    def to_table(self) -> pa.Table:
        """The canonical predictions table (``PREDICTIONS_SCHEMA``), one row per submitted mode."""
        a_idx, m_idx = np.nonzero(self.mode_valid)
        num_points = self.num_points
        xs = self.xy[a_idx, m_idx, :, 0].reshape(-1)
        ys = self.xy[a_idx, m_idx, :, 1].reshape(-1)
        offsets = pa.array(np.arange(a_idx.size + 1, dtype=np.int32) * num_points)
        prob = self.probability[a_idx, m_idx]
        columns = [
            pa.array(self.scenario_id[a_idx].tolist(), pa.string()),
            pa.array(self.track_id[a_idx].tolist(), pa.string()),
            pa.array(m_idx.astype(np.int32)),
            pa.array(prob, pa.float64(), mask=np.isnan(prob) if not self.has_probability else None),
            pa.ListArray.from_arrays(offsets, pa.array(xs)),
            pa.ListArray.from_arrays(offsets, pa.array(ys)),
        ]
        return pa.Table.from_arrays(columns, schema=PREDICTIONS_SCHEMA)


def predictions_table(
    scenario_id: AnyArray | list[str],
    track_id: AnyArray | list[str],
    xy: FloatArray,
    probability: FloatArray | None = None,
) -> pa.Table:
    """Build a predictions table from arrays of A tracks with M modes each.

    Args:
        scenario_id: (A,) str (a list, or an object or unicode array), the scenario of each track.
        track_id: (A,) str, likewise.
        xy: (A, M, T, 2) float64 predicted positions [m].
        probability: (A, M) float64 mode probabilities, or None (no probabilities).
    """
    xy = np.asarray(xy, dtype=np.float64)
    num_tracks, num_modes = xy.shape[:2]
    prob = np.full((num_tracks, num_modes), np.nan) if probability is None else np.asarray(probability, float)
    return PredictionSet(
        scenario_id=np.asarray(scenario_id, dtype=object),
        track_id=np.asarray(track_id, dtype=object),
        xy=xy,
        probability=prob,
        mode_valid=np.ones((num_tracks, num_modes), dtype=bool),
        has_probability=probability is not None,
    ).to_table()


def write_predictions(table: pa.Table | PredictionSet, path: Path | str) -> None:
    """Write a predictions table to Parquet (zstd), atomically."""
    if isinstance(table, PredictionSet):
        table = table.to_table()
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    atomic_write_bytes(Path(path), sink.getvalue())


def as_prediction_set(predictions: PredictionSet | Path | str | pa.Table | pl.DataFrame) -> PredictionSet:
    """``predictions`` itself when already a :class:`PredictionSet`, else :func:`read_predictions` of it."""
    return predictions if isinstance(predictions, PredictionSet) else read_predictions(predictions)


def _first_row_error(reason: str, source: str, frame: pl.DataFrame, mask: BoolArray) -> InputError:
    """An error naming the first offending row (its index in the input table), scenario and track.

    ``mask`` is (rows,) bool over ``frame``'s rows, True where the row is bad.
    """
    i = int(np.flatnonzero(mask)[0])
    count = int(mask.sum())
    more = f" ({count} rows in all)" if count > 1 else ""
    return InputError(
        f"track {frame['track_id'][i]!r}: {reason}{more}",
        file=source,
        scenario_id=str(frame["scenario_id"][i]),
        row=int(frame["row"][i]),
    )


def read_predictions(source: Path | str | pa.Table | pl.DataFrame) -> PredictionSet:
    """Read and structurally validate a predictions table (a Parquet path or an in-memory table).

    Raises:
        InputError naming the file, scenario, track and reason for every structural problem.
    """
    if isinstance(source, (str, Path)):
        name = str(source)
        if not Path(source).exists():
            raise InputError("predictions file not found", file=name)
        try:
            table = read_parquet(source)
        except (OSError, pa.ArrowInvalid) as exc:
            raise InputError(f"not a readable Parquet file ({exc})", file=name) from exc
    elif isinstance(source, pl.DataFrame):
        name, table = "<table>", source.to_arrow()
    else:
        name, table = "<table>", source
    columns = set(table.column_names)
    for required in ("scenario_id", "track_id", "mode"):
        if required not in columns:
            raise InputError(f"predictions table has no {required!r} column", file=name, column=required)
    prob_col = next((c for c in PROBABILITY_ALIASES if c in columns), None)
    if {"x", "y"} <= columns:
        x_col, y_col = table.column("x"), table.column("y")
    elif "trajectory" in columns:
        x_col, y_col = _split_interleaved(table.column("trajectory"), name, table)
    else:
        raise InputError("predictions table needs list columns 'x' and 'y' (or 'trajectory')", file=name)

    frame = pl.from_arrow(
        pa.table(
            {
                "scenario_id": table.column("scenario_id").cast(pa.string()),
                "track_id": table.column("track_id").cast(pa.string()),
                "mode": table.column("mode"),
                "probability": table.column(prob_col).cast(pa.float64())
                if prob_col
                else pa.nulls(table.num_rows, pa.float64()),
                "n_x": pc.list_value_length(x_col),
                "n_y": pc.list_value_length(y_col),
                "row": pa.array(np.arange(table.num_rows, dtype=np.int64)),
            }
        )
    )
    assert isinstance(frame, pl.DataFrame)
    if frame.height == 0:
        raise InputError("predictions table has no rows", file=name)
    for column in ("scenario_id", "track_id", "mode"):
        nulls = frame[column].is_null().to_numpy()
        if nulls.any():
            row = int(np.flatnonzero(nulls)[0])
            raise InputError(f"null {column}", file=name, row=row, column=column)
    bad_len = (frame["n_x"].is_null() | frame["n_y"].is_null() | (frame["n_x"] != frame["n_y"])).to_numpy()
    if bad_len.any():
        raise _first_row_error("x and y have different lengths (or are null)", name, frame, bad_len)
    modes = frame["mode"].to_numpy()
    if (modes < 0).any():
        raise _first_row_error("negative mode index", name, frame, modes < 0)
    has_probability = prob_col is not None and frame["probability"].null_count() < frame.height
    if prob_col is not None:
        p = frame["probability"].to_numpy()
        bad_p = ~np.isfinite(p) if has_probability else np.zeros(frame.height, dtype=bool)
        if has_probability and bad_p.any():
            raise _first_row_error(f"{prob_col} is null, NaN or infinite", name, frame, bad_p)

    frame = frame.sort(["scenario_id", "track_id", "mode"])
    key_change = (frame["scenario_id"] != frame["scenario_id"].shift(1)) | (
        frame["track_id"] != frame["track_id"].shift(1)
    )
    new_track = key_change.fill_null(True).to_numpy()
    track_of_row = np.cumsum(new_track) - 1
    dup = ~new_track & (frame["mode"] == frame["mode"].shift(1)).fill_null(False).to_numpy()
    if dup.any():
        raise _first_row_error("the same mode appears twice", name, frame, dup)
    num_tracks = int(track_of_row[-1]) + 1
    track_start = np.flatnonzero(new_track)
    rank = np.arange(frame.height) - track_start[track_of_row]  # 0.. within the track, in mode order
    num_modes = int(rank.max()) + 1

    points = frame["n_x"].to_numpy().astype(np.int64)
    first_points = points[track_start][track_of_row]
    if (points != first_points).any():
        raise _first_row_error(
            "modes of one track have different numbers of points", name, frame, points != first_points
        )
    if np.unique(points).size > 1:
        mismatch = points != points[0]
        raise _first_row_error(
            f"has {points[mismatch][0]} points while others have {points[0]}", name, frame, mismatch
        )
    num_points = int(points[0])
    if num_points == 0:
        raise InputError("trajectories have no points", file=name)

    # Coordinates, in the sorted row order.
    order = frame["row"].to_numpy()
    flat_x = _flat_values(x_col).reshape(-1, num_points)[order]
    flat_y = _flat_values(y_col).reshape(-1, num_points)[order]
    bad_xy = ~(np.isfinite(flat_x).all(axis=1) & np.isfinite(flat_y).all(axis=1))
    if bad_xy.any():
        raise _first_row_error("trajectory has NaN or infinite coordinates", name, frame, bad_xy)

    xy = np.full((num_tracks, num_modes, num_points, 2), np.nan)
    xy[track_of_row, rank, :, 0] = flat_x
    xy[track_of_row, rank, :, 1] = flat_y
    probability = np.full((num_tracks, num_modes), np.nan)
    if has_probability:
        probability[track_of_row, rank] = frame["probability"].to_numpy()
    mode_valid = np.zeros((num_tracks, num_modes), dtype=bool)
    mode_valid[track_of_row, rank] = True
    return PredictionSet(
        scenario_id=np.asarray(frame["scenario_id"].to_numpy()[track_start], dtype=object),
        track_id=np.asarray(frame["track_id"].to_numpy()[track_start], dtype=object),
        xy=xy,
        probability=probability,
        mode_valid=mode_valid,
        has_probability=has_probability,
        source=name,
    )


def _flat_values(column: pa.ChunkedArray | pa.Array) -> FloatArray:
    """All list elements of a list column as one float64 array (nulls inside lists -> NaN)."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    return pc.list_flatten(column).cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64)


def _split_interleaved(column: pa.ChunkedArray, name: str, table: pa.Table) -> tuple[pa.Array, pa.Array]:
    """Split an interleaved ``trajectory`` list column (x0, y0, x1, y1, ...) into x and y lists."""
    column = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    lengths = pc.list_value_length(column).fill_null(-1).to_numpy()
    odd = (lengths < 0) | (lengths % 2 == 1)
    if odd.any():
        row = int(np.flatnonzero(odd)[0])
        raise InputError(
            f"track {table.column('track_id')[row].as_py()!r}: 'trajectory' must hold an even number of values",
            file=name,
            scenario_id=str(table.column("scenario_id")[row].as_py()),
            row=row,
        )
    values = _flat_values(column)
    offsets = np.concatenate(([0], np.cumsum(lengths // 2))).astype(np.int32)
    xs, ys = values[0::2], values[1::2]
    return (
        pa.ListArray.from_arrays(pa.array(offsets), pa.array(xs)),
        pa.ListArray.from_arrays(pa.array(offsets), pa.array(ys)),
    )
