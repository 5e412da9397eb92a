"""Kinematics derived from positions, under the rule that no difference crosses the current step.

Sources without velocity or heading (Argoverse 1) get them from finite differences over the real time
stamps; masking re-derives them from what a split observes. Both use :func:`derive_kinematics` with
the same *segments*: each track is cut into its history (steps ``0..current_step``) and its future
(steps ``current_step + 1..``), and inside a segment into runs of consecutive valid steps. A
difference never leaves its run, so

- a history step uses only steps ``<= current_step``: central ``(p[i+1] - p[i-1]) / (t[i+1] - t[i-1])``
  inside a run, one-sided at the run's ends, hence backward ``(p[c] - p[c-1]) / (t[c] - t[c-1])`` at
  the current step ``c``;
- a future step uses only future steps: the first future step ``c + 1`` takes the forward difference
  to ``c + 2``, not the current state (the future is ground truth and owes nothing to the history);
- a lone observation (a run of one step) has no velocity (null) and its heading is 0; a run that never
  reaches ``heading_min_speed`` takes the direction of its net displacement (0 when it has none).
  These headings say nothing about the object's orientation: the schema needs a finite heading on a
  valid row.

The rule's id (:data:`RULE`) is recorded in the manifest of every dataset and split whose kinematics
were derived this way (``config.kinematics``), so a dataset made before it is recognisable.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata import geometry
from rmpdata.arrays import AnyArray, BoolArray, Float32Array, FloatArray, IntArray

#: Id of the derivation rule recorded in manifests (``config.kinematics.rule``).
RULE = "no-crossing-current-step"
#: What :data:`RULE` means, in one line (``rmpdata info`` and the manifest notes).
RULE_TEXT = "kinematics derived without crossing the current step"
#: Columns a derivation fills.
DERIVED_COLUMNS: tuple[str, ...] = ("heading", "vx", "vy")
DEFAULT_HEADING_MIN_SPEED = 0.5
_PI32 = np.float32(np.pi)


def segment_starts(step: IntArray, current_step: IntArray | int) -> BoolArray:
    """(R,) bool: rows that start a segment, the first step of a track and the first future step.

    Args:
        step: (R,) int step of each row of a dense grid (every track starts at step 0).
        current_step: the last observed step, a scalar or (R,) per row.
    """
    step = np.asarray(step)
    return (step == 0) | (step == np.asarray(current_step) + 1)


def derive_kinematics(
    x: FloatArray,
    y: FloatArray,
    t: FloatArray,
    valid: BoolArray,
    segment_start: BoolArray,
    heading_min_speed: float = DEFAULT_HEADING_MIN_SPEED,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Velocity and heading of flat rows from positions, differences never leaving a segment's runs.

    Args:
        x: (R,) float64 x positions in metres (any value where invalid).
        y: (R,) float64 y positions in metres (any value where invalid).
        t: (R,) float64 time of each row in seconds (strictly increasing within a track).
        valid: (R,) bool, the position exists.
        segment_start: (R,) bool, the row starts a segment (:func:`segment_starts`); segments are
            contiguous runs of rows in step order.
        heading_min_speed: m/s below which the heading is held from the nearest faster step of the run.

    Returns:
        ``(vx, vy, heading)``: (R,) float64 m/s (NaN where undefined: invalid rows and lone
        observations) and (R,) float64 radians in ``[-pi, pi)`` (NaN exactly where invalid).
    """
    valid = np.asarray(valid, dtype=bool)
    vx, vy = geometry.finite_difference_velocity(x, y, t, valid, segment_start)
    heading = geometry.heading_from_velocity(vx, vy, valid, segment_start, heading_min_speed)
    heading = geometry.fill_undefined_heading(heading, x, y, valid, segment_start)
    return vx, vy, heading


def derive_history_grid(
    x: FloatArray, y: FloatArray, t: FloatArray, valid: BoolArray, heading_min_speed: float
) -> dict[str, FloatArray]:
    """:func:`derive_kinematics` on (N, H) history grids (one segment per row).

    Args:
        x: (N, H) float64 x positions, metres.
        y: (N, H) float64 y positions, metres.
        t: (N, H) float64 time of each step, seconds.
        valid: (N, H) bool, the position was observed.
        heading_min_speed: m/s below which the heading is held from the nearest faster step.

    Returns:
        ``{"vx", "vy", "heading"}`` -> (N, H) float64 (m/s, rad), NaN where undefined.
    """
    n, h = valid.shape
    start = np.zeros((n, h), dtype=bool)
    start[:, 0] = True
    vx, vy, heading = derive_kinematics(
        np.ascontiguousarray(x, dtype=np.float64).ravel(),
        np.ascontiguousarray(y, dtype=np.float64).ravel(),
        np.ascontiguousarray(t, dtype=np.float64).ravel(),
        valid.ravel(),
        start.ravel(),
        heading_min_speed,
    )
    return {"vx": vx.reshape(n, h), "vy": vy.reshape(n, h), "heading": heading.reshape(n, h)}


def float_values(values: FloatArray, keep: BoolArray, kind: pa.DataType) -> tuple[AnyArray, BoolArray]:
    """Values and validity as a column of ``kind`` stores them: nulls where ``keep`` is False or NaN.

    Headings (float32) stay in ``[-pi, pi)`` after the cast: an angle just below pi rounds to
    float32(pi), which is mapped to -pi.

    Args:
        values: (R,) float64.
        keep: (R,) bool, False where the row is null whatever its value.
        kind: the Arrow float type of the column (``pa.float32()`` or ``pa.float64()``).

    Returns:
        ``(values, valid)``: (R,) of ``kind``'s numpy dtype (0 under nulls) and (R,) bool.
    """
    values = np.asarray(values, dtype=np.float64)
    valid = np.asarray(keep, dtype=bool) & np.isfinite(values)
    out = np.where(valid, values, 0.0).astype(np.dtype(kind.to_pandas_dtype()))
    return out, valid


def heading_values(heading: FloatArray, keep: BoolArray) -> tuple[Float32Array, BoolArray]:
    """float32 headings in ``[-pi, pi)`` with their validity (see :func:`float_values`)."""
    out, valid = float_values(heading, keep, pa.float32())
    out[out >= _PI32] = -_PI32
    return out, valid


def column_array(name: str, values: FloatArray, keep: BoolArray, kind: pa.DataType) -> pa.Array:
    """A derived column (``heading`` wrapped as in :func:`heading_values`) as an Arrow array of ``kind``.

    ``values`` are ``(R,) float64`` (m/s for velocities, rad for heading), ``keep`` the ``(R,) bool`` rows
    to keep (others, and NaN values, become nulls).
    """
    if name == "heading":
        out, valid = heading_values(values, keep)
    else:
        out, valid = float_values(values, keep, kind)
    return pa.array(out, type=kind, mask=~valid)


@dataclass(frozen=True)
class Rederive:
    """Which observed columns a split re-derives from its observed (noisy) positions, and how.

    Attributes:
        columns: a subset of :data:`DERIVED_COLUMNS`; empty: the split keeps the parent's values.
        heading_min_speed: m/s, as in :func:`derive_kinematics`.
        mode: ``keep`` (only the columns the parent flags as derived) or ``rederive`` (all of them).
    """

    columns: tuple[str, ...] = ()
    heading_min_speed: float = DEFAULT_HEADING_MIN_SPEED
    mode: str = "keep"

    def __bool__(self) -> bool:
        return bool(self.columns)

    def to_json(self) -> dict[str, Any]:
        """The manifest record (``config.kinematics`` of a split)."""
        out: dict[str, Any] = {"mode": self.mode, "rederived_columns": list(self.columns)}
        if self.columns:
            out.update(rule=RULE, heading_min_speed=self.heading_min_speed, text=RULE_TEXT)
        return out

    @classmethod
    def from_json(cls, record: Mapping[str, Any] | None) -> Rederive:
        """Inverse of :meth:`to_json` (``None``, e.g. a split made before the rule: nothing re-derived)."""
        if not record:
            return cls()
        return cls(
            columns=tuple(str(c) for c in record.get("rederived_columns", ())),
            heading_min_speed=float(record.get("heading_min_speed", DEFAULT_HEADING_MIN_SPEED)),
            mode=str(record.get("mode", "keep")),
        )


def parent_derived_columns(config: Mapping[str, Any]) -> tuple[str, ...]:
    """The kinematic columns a dataset's stage config flags as derived (``derived_columns``), in order."""
    flagged = config.get("derived_columns") or {}
    return tuple(c for c in DERIVED_COLUMNS if c in flagged)


def plan_rederive(parent_config: Mapping[str, Any], mode: str) -> Rederive:
    """What a split of a dataset with stage config ``parent_config`` re-derives under ``mode``.

    ``keep`` re-derives the columns the parent flags as derived (AV1: all three; WOMD, AV2: none, their
    kinematics come from the source); ``rederive`` re-derives all of :data:`DERIVED_COLUMNS`.
    """
    columns = DERIVED_COLUMNS if mode == "rederive" else parent_derived_columns(parent_config)
    record = parent_config.get("kinematics") or {}
    speed = record.get("heading_min_speed", parent_config.get("heading_min_speed"))
    return Rederive(
        columns=tuple(columns),
        heading_min_speed=float(speed) if speed is not None else DEFAULT_HEADING_MIN_SPEED,
        mode=mode,
    )


def describe(config: Mapping[str, Any]) -> str | None:
    """One line on how a dataset's kinematics were made (``rmpdata info``), ``None`` if from the source."""
    record = config.get("kinematics") or {}
    derived = parent_derived_columns(config) or tuple(record.get("rederived_columns", ()))
    if not derived:
        return None
    names = ", ".join(derived)
    if record.get("rule") == RULE:
        return f"{names}: {RULE_TEXT}"
    return (
        f"{names}: derived by an older rule that crosses the current step (the next state leaks into the "
        "current one); re-convert the dataset"
    )


def history_times(timestamps: pa.Array | pa.ChunkedArray, num_steps: int) -> FloatArray:
    """(S, num_steps) float64 seconds from a scenarios table's ``timestamps_s`` lists.

    Raises:
        ValueError when a scenario's list is null or not ``num_steps`` long.
    """
    if isinstance(timestamps, pa.ChunkedArray):
        timestamps = timestamps.combine_chunks()
    if timestamps.null_count:
        raise ValueError("a scenario has no timestamps_s")
    lengths = pc.list_value_length(timestamps).to_numpy(zero_copy_only=False)
    if np.any(lengths != num_steps):
        raise ValueError(f"a scenario's timestamps_s is not {num_steps} long")
    flat = timestamps.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
    return flat.reshape(len(timestamps), num_steps)
