"""WOMD converter: the real sample (known counts, every value against the protobuf oracle), the converter
contract through the shared stage, round trips of synthetic scenes, corruption and skip_corrupt."""

from __future__ import annotations

import json

import numpy as np
import protobuf_bytes as pb
import pyarrow as pa
import pytest
import womd_oracle as oracle
from sample_data import sample_path

from rmpdata.converters import convert
from rmpdata.converters.womd import convert as womd
from rmpdata.converters.womd import proto as wp
from rmpdata.converters.womd import tfrecord
from rmpdata.converters.womd import writer as womd_writer
from rmpdata.dataset import schema
from rmpdata.errors import InputError
from rmpdata.synthetic import generate_scenes

SAMPLE = "womd/motion_data_one_scenario.tfrecord"


@pytest.fixture(scope="module")
def sample(shared_data):
    return oracle.read_sample(shared_data, SAMPLE)


def _by_track(agents: pa.Table, column: str) -> list:
    values = agents.column(column).to_pylist()
    steps = agents.column("step").to_pylist()
    return [v for v, s in zip(values, steps) if s == 0]


def test_sample_known_counts(sample):
    _, result, _ = sample
    scenarios, agents, map_table, signals = (
        result.tables[t] for t in ("scenarios", "agents", "map", "signals")
    )
    (row,) = scenarios.to_pylist()
    assert row["scenario_id"] == "637f20cafde22ff8"
    assert row["source"] == "womd" and row["num_steps"] == 91 and row["current_step"] == 10
    assert row["num_agents"] == 83 and row["num_polylines"] == 301
    assert len(row["timestamps_s"]) == 91 and row["timestamps_s"][0] == 0.0
    assert 8.99 < row["timestamps_s"][-1] < 9.01 and 0.0999 < row["dt"] < 0.1005
    assert agents.num_rows == 83 * 91
    types = _by_track(agents, "object_type")
    assert {t: types.count(t) for t in set(types)} == {"vehicle": 70, "pedestrian": 10, "cyclist": 3}
    assert set(_by_track(agents, "source_type")) == {"TYPE_VEHICLE", "TYPE_PEDESTRIAN", "TYPE_CYCLIST"}
    sdc = _by_track(agents, "is_sdc")
    assert sdc.index(True) == 82 and sum(sdc) == 1
    assert row["sdc_track_id"] == _by_track(agents, "track_id")[82]
    targets = {
        i: d
        for i, (t, d) in enumerate(zip(_by_track(agents, "is_target"), _by_track(agents, "difficulty")))
        if t
    }
    assert targets == {72: 1, 43: 1, 42: 2}
    assert _by_track(agents, "is_scored") == _by_track(agents, "is_target")
    assert not any(agents.column("is_interest").to_pylist())
    # The AV is valid at every step.
    sdc_rows = agents.filter(agents.column("is_sdc"))
    assert all(sdc_rows.column("valid").to_pylist())
    kinds = {}
    for index, kind in zip(
        map_table.column("polyline_index").to_pylist(), map_table.column("polyline_type").to_pylist()
    ):
        kinds.setdefault(index, kind)
    counts = {k: list(kinds.values()).count(k) for k in set(kinds.values())}
    assert counts == {
        "lane_center": 199,
        "road_line": 59,
        "road_edge": 28,
        "stop_sign": 8,
        "crosswalk": 4,
        "speed_bump": 3,
    }
    assert map_table.num_rows == 19636
    assert signals.num_rows > 0 and set(signals.column("step").to_pylist()) <= set(range(91))
    assert set(signals.column("state").to_pylist()) <= set(schema.SIGNAL_STATES)
    assert result.errors == [] and result.drops == []


@pytest.mark.parametrize("table", ["agents", "map", "signals"])
def test_sample_every_value_equals_protobuf_oracle(sample, table):
    _, result, scenario = sample
    expected = getattr(oracle, f"{table}_columns")(scenario)
    got = result.tables[table]
    for column, values in expected.items():
        actual = got.column(column).to_pylist()
        if got.schema.field(column).type == pa.float32():
            values = [None if v is None else float(np.float32(v)) for v in values]
        assert actual == values, f"{table}.{column} differs from the protobuf oracle"


def test_sample_invalid_states_are_null(sample):
    _, result, scenario = sample
    agents = result.tables["agents"]
    invalid = agents.filter(pa.compute.invert(agents.column("valid")))
    assert invalid.num_rows > 0
    for column in ("x", "y", "z", "heading", "vx", "vy", "length", "width", "height"):
        assert invalid.column(column).null_count == invalid.num_rows
    # The files keep a stray center_z on invalid states: the oracle sees it, the table must not.
    stray = [s for t in scenario.tracks for s in t.states if not s.valid and s.HasField("center_z")]
    assert stray


def test_convert_through_stage(shared_data, tmp_path):
    path = sample_path(shared_data, SAMPLE)
    summary = convert("womd", [str(path)], str(tmp_path / "out"), progress=False)
    assert summary.ok and summary.num_scenarios == 1
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["source"] == "womd"
    from rmpdata.dataset import open_dataset

    dataset = open_dataset(tmp_path / "out")
    assert dataset.agents.collect().height == 83 * 91
    assert womd.config({}) == {
        "converter": "womd",
        "verify_crc": True,
        "split": None,
    }
    assert manifest["parts"][0]["decoder"] in ("rmpdata-c", "rmpdata-numpy")


def test_infer_split(tmp_path):
    assert womd.infer_split("a/training.tfrecord-00000-of-01000") == "training"
    assert womd.infer_split("validation_interactive.tfrecord-00001-of-00150") == "validation_interactive"
    assert womd.infer_split("x/testing/shard.tfrecord") == "testing"
    assert womd.infer_split("motion_data_one_scenario.tfrecord") is None


# --- synthetic round trips -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synthetic():
    return generate_scenes(3, seed=7)


@pytest.fixture(scope="module")
def round_trip(synthetic, tmp_path_factory):
    path = tmp_path_factory.mktemp("womd") / "training.tfrecord-00000-of-00001"
    report = womd_writer.write_womd(synthetic, path)
    return path, report, womd.convert_file(path, split="training")


def test_round_trip_agents(synthetic, round_trip):
    _, report, result = round_trip
    before, after = synthetic["agents"], result.tables["agents"]
    assert report.num_scenarios == 3 and after.num_rows == before.num_rows
    # Every agents column but the types (compared below, through the WOMD enum), is_scored (WOMD's is the
    # target flag) and category (an Argoverse column).
    derived = ("object_type", "source_type", "is_scored", "category")
    same = [c for c in schema.schema_for("agents").names if c not in derived]
    for column in same:
        assert after.column(column).equals(before.column(column)), column
    expected_types = [
        oracle.OBJECT_TYPES[womd_writer.womd_object_type(t, s)]
        for t, s in zip(before.column("object_type").to_pylist(), before.column("source_type").to_pylist())
    ]
    assert after.column("object_type").to_pylist() == expected_types
    assert after.column("is_scored").equals(after.column("is_target"))


def test_round_trip_scenarios_and_signals(synthetic, round_trip):
    _, _, result = round_trip
    before, after = synthetic["scenarios"], result.tables["scenarios"]
    for column in ("scenario_id", "num_steps", "current_step", "timestamps_s", "sdc_track_id", "num_agents"):
        assert after.column(column).equals(before.column(column)), column
    assert np.allclose(after.column("dt").to_numpy(), before.column("dt").to_numpy())
    assert after.column("split").to_pylist() == ["training"] * 3
    assert result.tables["signals"].equals(synthetic["signals"])


def test_round_trip_map_every_feature_kind(synthetic, round_trip):
    _, report, result = round_trip
    before, after = synthetic["map"], result.tables["map"]
    kinds = set(before.column("polyline_type").to_pylist())
    assert {
        "lane_center",
        "road_line",
        "road_edge",
        "crosswalk",
        "speed_bump",
        "driveway",
        "stop_sign",
    } <= kinds
    # Native kinds come back unchanged, row for row; lane boundaries and drivable areas are mapped.
    mapped_kinds = {"lane_boundary", "drivable_area"}
    keep_before = before.filter(
        pa.compute.invert(pa.compute.is_in(before.column("polyline_type"), pa.array(sorted(mapped_kinds))))
    )

    def key(table):
        return pa.compute.binary_join_element_wise(
            table.column("scenario_id"), table.column("polyline_id"), "/"
        )

    keys = pa.array(sorted(set(key(keep_before).to_pylist())))
    keep_after = after.filter(pa.compute.is_in(key(after), keys))
    for column in (
        "scenario_id",
        "polyline_id",
        "point_index",
        "x",
        "y",
        "z",
        "polyline_type",
        "subtype",
        "speed_limit_mph",
        "related_ids",
    ):
        assert keep_after.column(column).equals(keep_before.column(column)), column
    assert after.column("is_intersection").null_count == after.num_rows
    # Every polyline survives (as some WOMD feature) with its points; drivable areas gain the closing point.
    n_area = len(
        set(
            before.filter(pa.compute.equal(before.column("polyline_type"), "drivable_area"))
            .column("polyline_id")
            .to_pylist()
        )
    )
    assert after.num_rows == before.num_rows + n_area
    assert report.mapped["drivable_area -> closed road_edge"] == n_area
    assert report.mapped["lane_boundary -> road_line"] > 0


def test_written_file_parses_with_protobuf(round_trip, synthetic):
    path, _, _ = round_trip
    scenarios = [oracle.parse(r.data) for r in tfrecord.read_records(path)]
    assert [s.scenario_id for s in scenarios] == synthetic["scenarios"].column("scenario_id").to_pylist()
    first = scenarios[0]
    assert len(first.tracks) == synthetic["scenarios"].column("num_agents")[0].as_py()
    assert all(len(t.states) == 91 for t in first.tracks)
    assert len(first.dynamic_map_states) == 91


# --- decoder robustness: encodings the spec allows -------------------------------------------------------


def _tiny_scenario(num_steps=3):
    scenario = wp.Scenario(scenario_id="00000000000000ab", current_time_index=1, sdc_track_index=1)
    scenario.timestamps_seconds.extend([0.0, 0.1, 0.2][:num_steps])
    for track_id, kind in ((5, 1), (-3 & 0x7FFFFFFF, 2)):
        pb.add_test_track(scenario, track_id, kind, num_steps)
    scenario.tracks_to_predict.add(track_index=0, difficulty=2)
    scenario.objects_of_interest.append(5)
    lane = scenario.map_features.add(id=100).lane
    lane.speed_limit_mph = 25.0
    lane.type = 2
    lane.entry_lanes.extend([1, 2, 300])
    for i in range(4):
        lane.polyline.add(x=i, y=2 * i, z=0.5)
    scenario.map_features.add(id=101).stop_sign.lane.extend([100, 7])
    scenario.map_features[-1].stop_sign.position.x = 3.0
    scenario.map_features[-1].stop_sign.position.y = 4.0
    scenario.map_features.add(id=102).crosswalk.polygon.add(x=1.0, y=1.0)
    scenario.map_features.add(id=103)  # no feature data -> dropped with a record
    for step in range(num_steps):
        dynamic = scenario.dynamic_map_states.add()
        dynamic.lane_states.add(lane=100, state=step + 4).stop_point.x = 1.0
    return scenario


def _convert_bytes(tmp_path, datas, name="t.tfrecord", **kw):
    path = tmp_path / name
    tfrecord.write_records(path, datas)
    return womd.convert_file(path, **kw)


def _assert_matches_oracle(result, scenario):
    for table in ("agents", "map", "signals"):
        expected = getattr(oracle, f"{table}_columns")(scenario)
        got = result.tables[table]
        for column, values in expected.items():
            if got.schema.field(column).type == pa.float32():
                values = [None if v is None else float(np.float32(v)) for v in values]
            assert got.column(column).to_pylist() == values, f"{table}.{column}"


def test_tiny_scenario_matches_oracle(tmp_path):
    scenario = _tiny_scenario()
    result = _convert_bytes(tmp_path, [scenario.SerializeToString()])
    _assert_matches_oracle(result, scenario)
    assert result.drops and result.drops[0]["polyline_id"] == "103"
    assert result.tables["map"].column("related_ids").to_pylist()[4] == ["100", "7"]


def test_unknown_fields_packed_timestamps_and_any_field_order(tmp_path):
    scenario = _tiny_scenario()
    # Re-encode: timestamps packed (field 1, wire type 2), unknown fields at top level, fields reversed.
    import struct

    packed = pb.field(1, 2, pb.varint(24) + struct.pack("<3d", 0.0, 0.1, 0.2))
    unknown = (
        pb.field(99, 2, pb.varint(0))
        + pb.field(98, 0, pb.varint(12345))
        + pb.field(97, 5, b"abcd")
        + pb.field(96, 1, bytes(8))
    )
    stripped = wp.Scenario()
    stripped.CopyFrom(scenario)
    stripped.ClearField("timestamps_seconds")
    names = [descriptor.name for descriptor, _ in stripped.ListFields()]
    pieces = []
    for name in names:
        one = wp.Scenario()
        one.CopyFrom(stripped)
        for other in names:
            if other != name:
                one.ClearField(other)
        pieces.append(one.SerializeToString())
    reordered = unknown + b"".join(reversed(pieces)) + packed
    parsed = oracle.parse(reordered)
    parsed.DiscardUnknownFields()
    assert parsed == scenario  # the same message to protobuf
    result = _convert_bytes(tmp_path, [reordered])
    _assert_matches_oracle(result, scenario)


def test_states_in_unusual_layouts(tmp_path):
    import struct

    scenario = _tiny_scenario()
    base = scenario.SerializeToString()
    track = wp.Track(id=77, object_type=3)
    odd = []
    for i in range(3):
        body = (
            pb.field(11, 0, b"\x01")
            + pb.field(3, 1, struct.pack("<d", 9.0 + i))
            + pb.field(50, 2, pb.varint(2) + b"zz")
        )
        body += pb.field(2, 1, struct.pack("<d", -1.0 - i)) + pb.field(8, 5, struct.pack("<f", 0.5))
        body += pb.field(2, 1, struct.pack("<d", 42.0 + i))  # repeated scalar: the last one wins
        odd.append(pb.field(3, 2, pb.varint(len(body)) + body))
    extra_track = track.SerializeToString() + b"".join(odd)
    data = base + pb.field(2, 2, pb.varint(len(extra_track)) + extra_track)
    expected = oracle.parse(data)
    result = _convert_bytes(tmp_path, [data])
    _assert_matches_oracle(result, expected)
    agents = result.tables["agents"]
    assert agents.column("x").to_pylist()[-3:] == [42.0, 43.0, 44.0]
    assert agents.column("length").to_pylist()[-1] is None  # valid but absent -> null


def test_many_states_take_the_bulk_path_and_agree(tmp_path):
    rng = np.random.default_rng(0)
    scenario = _tiny_scenario(3)
    for k in range(40):
        track = scenario.tracks.add(id=1000 + k, object_type=int(rng.integers(0, 5)))
        for _ in range(3):
            fields = {
                name: float(rng.normal())
                for name in (
                    "center_x",
                    "center_y",
                    "center_z",
                    "length",
                    "width",
                    "height",
                    "heading",
                    "velocity_x",
                    "velocity_y",
                )
            }
            drop = rng.random(len(fields)) < 0.15
            fields = {k2: v for (k2, v), d in zip(fields.items(), drop) if not d}
            track.states.add(valid=bool(rng.random() < 0.8), **fields)
    result = _convert_bytes(tmp_path, [scenario.SerializeToString()])
    _assert_matches_oracle(result, scenario)


# --- bad input -------------------------------------------------------------------------------------------


def _three_scenarios():
    out = []
    for i in range(3):
        scenario = _tiny_scenario()
        scenario.scenario_id = f"{i:016x}"
        out.append(scenario.SerializeToString())
    return out


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda s: s.tracks[0].states.add(valid=True), "has 4 states but the scenario has 3 timestamps"),
        (lambda s: setattr(s, "sdc_track_index", 9), "sdc_track_index 9"),
        (lambda s: s.tracks_to_predict.add(track_index=5), "tracks_to_predict index 5"),
        (lambda s: s.objects_of_interest.append(999), "objects_of_interest id 999"),
        (lambda s: s.ClearField("scenario_id"), "no scenario_id"),
        (lambda s: setattr(s, "current_time_index", 3), "current_time_index 3"),
        (
            lambda s: s.tracks.add(id=5, object_type=1).states.extend(s.tracks[0].states),
            "track id 5 appears twice",
        ),
    ],
)
def test_inconsistent_scenario_is_an_input_error(tmp_path, mutate, reason):
    datas = _three_scenarios()
    bad = _tiny_scenario()
    bad.scenario_id = "badbadbadbadbad0"
    mutate(bad)
    datas[1] = bad.SerializeToString()
    with pytest.raises(InputError, match=reason) as info:
        _convert_bytes(tmp_path, datas)
    assert info.value.record == 1 and info.value.offset == 16 + len(datas[0])
    result = _convert_bytes(tmp_path, datas, skip_corrupt=True)
    assert result.tables["scenarios"].column("scenario_id").to_pylist() == [f"{0:016x}", f"{2:016x}"]
    assert (
        len(result.errors) == 1 and result.errors[0]["record"] == 1 and reason in result.errors[0]["reason"]
    )


def test_bytes_that_are_not_a_scenario(tmp_path):
    datas = _three_scenarios()
    datas[2] = b"\x0a\x05hello world, definitely not a scenario"
    with pytest.raises(InputError, match="malformed Scenario|no scenario_id|timestamps") as info:
        _convert_bytes(tmp_path, datas)
    assert info.value.record == 2
    # A truncated Scenario (valid framing, cut payload).
    datas[2] = _three_scenarios()[2][:-7]
    with pytest.raises(InputError, match="malformed") as info:
        _convert_bytes(tmp_path, datas)
    assert info.value.record == 2


@pytest.mark.parametrize(
    ("where", "reason"),
    [("length", "length CRC"), ("payload", "data CRC"), ("crc", "data CRC"), ("cut", "truncated")],
)
def test_corrupt_file_errors_and_skip_corrupt(tmp_path, where, reason):
    datas = _three_scenarios()
    path = tmp_path / "c.tfrecord"
    tfrecord.write_records(path, datas)
    offsets = [r.offset for r in tfrecord.read_records(path)]
    raw = bytearray(path.read_bytes())
    target = 1 if where != "cut" else 2
    if where == "length":
        raw[offsets[1] + 1] ^= 0x40
    elif where == "payload":
        raw[offsets[1] + 12 + 100] ^= 0x01
    elif where == "crc":
        raw[offsets[2] - 1] ^= 0x01
    else:
        raw = raw[: offsets[2] + 500]
    path.write_bytes(bytes(raw))
    with pytest.raises(InputError, match=reason) as info:
        womd.convert_file(path)
    assert (
        info.value.file == str(path) and info.value.record == target and info.value.offset == offsets[target]
    )
    result = womd.convert_file(path, skip_corrupt=True)
    kept = [f"{i:016x}" for i in range(3) if i != target]
    assert result.tables["scenarios"].column("scenario_id").to_pylist() == kept
    assert [e["record"] for e in result.errors] == [target]
    assert result.tables["agents"].num_rows == 2 * 2 * 3


def test_stage_failure_writes_nothing_and_skip_corrupt_records(tmp_path):
    datas = _three_scenarios()
    good = tmp_path / "in" / "training.tfrecord-00000-of-00002"
    bad = tmp_path / "in" / "training.tfrecord-00001-of-00002"
    good.parent.mkdir()
    tfrecord.write_records(good, datas)
    tfrecord.write_records(bad, datas)
    raw = bytearray(bad.read_bytes())
    raw[40] ^= 0xFF
    bad.write_bytes(bytes(raw))
    summary = convert("womd", [str(tmp_path / "in")], str(tmp_path / "out"), progress=False)
    assert not summary.ok and summary.failures[0]["part"] == "part-00001"
    assert summary.failures[0]["record"] == 0 and summary.failures[0]["file"] == str(bad)
    assert not (tmp_path / "out" / "agents" / "part-00001.parquet").exists()
    summary = convert(
        "womd", [str(tmp_path / "in")], str(tmp_path / "skip"), progress=False, skip_corrupt=True
    )
    assert summary.ok and summary.num_scenarios == 5
    manifest = json.loads((tmp_path / "skip" / "manifest.json").read_text())
    assert manifest["errors"][0]["record"] == 0 and "data CRC" in manifest["errors"][0]["reason"]
    split = open_split(tmp_path / "skip")
    assert split == {"training"}


def open_split(path):
    from rmpdata.dataset import open_dataset

    return set(open_dataset(path).scenarios.collect()["split"].to_list())


def test_empty_file_gives_zero_scenarios_and_a_warning(tmp_path, caplog):
    path = tmp_path / "empty.tfrecord"
    path.write_bytes(b"")
    with caplog.at_level("WARNING"):
        result = womd.convert_file(path)
    assert all(t.num_rows == 0 for t in result.tables.values())
    assert "no records" in caplog.text and result.extra["warnings"]
    for name, table in result.tables.items():
        assert table.schema.equals(schema.schema_for(name), check_metadata=False)


def test_known_field_with_wrong_wire_type_is_an_error(tmp_path):
    base = _tiny_scenario().SerializeToString()
    lane_body = pb.field(8, 0, b"\x01")  # LaneCenter.polyline must be a message, not a varint
    feature = pb.field(1, 0, pb.varint(555)) + pb.field(3, 2, pb.varint(len(lane_body)) + lane_body)
    data = base + pb.field(8, 2, pb.varint(len(feature)) + feature)
    with pytest.raises(InputError, match="wrong wire type") as info:
        _convert_bytes(tmp_path, [data])
    assert info.value.record == 0 and info.value.scenario_id == "00000000000000ab"
