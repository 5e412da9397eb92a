import pyarrow as pa
import pytest

from rmpdata.dataset import schema


def test_conform_casts_orders_and_fills_nullable_columns():
    table = pa.table(
        {
            "step": pa.array([1, 0], pa.int64()),
            "scenario_id": ["s", "s"],
        }
    )
    with pytest.raises(ValueError, match="required column 'track_id' is missing"):
        schema.conform(table, "agents")
    signals = pa.table(
        {"scenario_id": ["s"], "step": pa.array([3], pa.int64()), "lane_id": ["7"], "state": ["go"]}
    )
    out = schema.conform(signals, "signals")
    assert out.schema.names == schema.SIGNALS_SCHEMA.names
    assert out.column("step").type == pa.int32()
    assert out.column("stop_x").null_count == 1


def test_conform_rejects_columns_not_in_the_schema():
    table = schema.empty_table("signals").append_column("extra", pa.array([], pa.int8()))
    with pytest.raises(ValueError, match="not in the schema: extra"):
        schema.conform(table, "signals")


def test_split_schema_has_ground_truth_beside_observed_columns():
    names = schema.schema_for("agents", split=True).names
    assert names[: len(schema.AGENTS_SCHEMA)] == schema.AGENTS_SCHEMA.names
    assert {"gt_valid", "gt_x", "gt_y", "gt_heading", "gt_vx", "gt_vy", "gt_track_id"} <= set(names)
    with pytest.raises(KeyError, match="unknown table"):
        schema.schema_for("lanes")


def test_enums_cover_the_design():
    assert "riderless_bicycle" in schema.OBJECT_TYPES and "unknown" in schema.OBJECT_TYPES
    assert schema.POLYGON_TYPES <= set(schema.POLYLINE_TYPES)
    assert len(schema.SIGNAL_STATES) == 9
