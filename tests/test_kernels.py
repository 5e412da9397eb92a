"""The compiled kernels (rmpdata.features._kernels) give exactly what the numpy paths give, bit for bit.

Segmentation and relative motion run both ways on the same inputs: the real WOMD and AV2 sample
maps, synthetic scenes of every source layout under several segmentation configs, crafted maps with
long edges, gaps, repeated points and missing z, and scenes whose agents have masked steps. Float columns
are compared as bit patterns. The tests skip when the extension is not built (set ``RMPDATA_REQUIRE_C=1``
to make that a failure, as where a C compiler is known to be present).
"""

from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np
import pyarrow as pa
import pytest
from sample_data import extension_missing

import rmpdata
from rmpdata.dataset.schema import conform
from rmpdata.errors import InputError
from rmpdata.features import kernels, relative, segments
from rmpdata.synthetic import SceneConfig, generate_scenes

if kernels.built is None:
    extension_missing("rmpdata.features._kernels is not built", module_level=True)

CONFIGS = {
    "default": segments.SegmentConfig(),
    "greedy-short": segments.SegmentConfig(max_points=7, max_gap_m=0.3, balance_chunks=False),
    "densify-all": segments.SegmentConfig(densify_m=0.4),
    "densify-polygons": segments.segment_config_for("womd"),
}


@pytest.fixture
def use(monkeypatch):
    """``use(True)``: the compiled kernels; ``use(False)``: the numpy paths."""

    def choose(compiled: bool) -> None:
        monkeypatch.setattr(kernels, "fast", kernels.built if compiled else None)

    return choose


def assert_same_arrays(a: np.ndarray, b: np.ndarray, name: str) -> None:
    assert a.dtype == b.dtype and a.shape == b.shape, (name, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype.kind == "f":
        assert np.array_equal(a.view(f"u{a.itemsize}"), b.view(f"u{b.itemsize}")), name
    else:
        assert np.array_equal(a, b), name


def both_segmentations(use, table: pa.Table, config: segments.SegmentConfig):
    use(True)
    fast = segments.segment_map(table, config)
    use(False)
    reference = segments.segment_map(table, config)
    for f in dataclasses.fields(fast):
        got, want = getattr(fast, f.name), getattr(reference, f.name)
        if isinstance(got, np.ndarray):
            assert_same_arrays(np.ascontiguousarray(got), np.ascontiguousarray(want), f.name)
        elif f.name not in ("labels", "points_source"):
            assert got == want, f.name
    # The per-point arrays (made on first use by the compiled path) and the labels.
    for name in ("point_x", "point_y", "point_segment", "point_row", "point_is_original"):
        assert_same_arrays(getattr(fast, name), getattr(reference, name), name)
    assert fast.polyline_id.tolist() == reference.polyline_id.tolist()
    assert fast.subtype.tolist() == reference.subtype.tolist()
    return fast


@pytest.mark.parametrize("config", sorted(CONFIGS))
@pytest.mark.parametrize("layout", ["womd", "av1", "av2"])
def test_segmentation_is_identical_on_synthetic_maps(use, layout, config):
    scene_config = {"womd": SceneConfig.womd, "av1": SceneConfig.av1, "av2": SceneConfig.av2}[layout]()
    table = generate_scenes(3, seed=11, config=scene_config)["map"]
    assert len(both_segmentations(use, table, CONFIGS[config])) > 100


REAL_SAMPLES = {
    "womd": "womd/motion_data_one_scenario.tfrecord",
    "av2": "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151",
}  # the AV1 sample has no city maps (see ../shared/data/README.md): its maps are the synthetic av1 layout


@pytest.fixture(scope="module", params=sorted(REAL_SAMPLES))
def real_map(request, shared_data, tmp_path_factory):
    from sample_data import sample_path

    source = request.param
    sample = sample_path(shared_data, REAL_SAMPLES[source])
    from rmpdata.converters import convert

    path = tmp_path_factory.mktemp(source) / "ds"
    convert(source, [str(sample)], str(path), progress=False)
    return source, rmpdata.open(path)


def test_segmentation_is_identical_on_real_maps(use, real_map):
    source, dataset = real_map
    table = dataset.map.collect().to_arrow()
    for config in (*CONFIGS.values(), segments.segment_config_for(source)):
        both_segmentations(use, table, config)


def crafted_map() -> pa.Table:
    """Long edges, a gap, repeated points, a single point, a polygon, missing z, two scenarios."""
    rows = {k: [] for k in ("scenario_id", "polyline_id", "polyline_index", "point_index", "x", "y", "z")}
    types, subtypes = [], []
    shapes = [
        ("a", "lane_center", [(0, 0), (0.3, 0), (0.3, 0), (5.0, 0.1), (5.2, 0.1), (9, 3)]),
        ("a", "crosswalk", [(1, 1), (4, 1), (4, 3), (1, 3)]),
        ("a", "stop_sign", [(2, 2)]),
        ("b", "road_edge", [(100, 100 + 0.45 * i) for i in range(57)]),
        ("b", "lane_center", [(-1e6, 3e6), (-1e6 + 2.5, 3e6 - 0.25)]),
    ]
    index = {"a": 0, "b": 0}
    for scenario, kind, points in shapes:
        for j, (x, y) in enumerate(points):
            rows["scenario_id"].append(scenario)
            rows["polyline_id"].append(f"{scenario}{index[scenario]}")
            rows["polyline_index"].append(index[scenario])
            rows["point_index"].append(j * 2)
            rows["x"].append(float(x))
            rows["y"].append(float(y))
            rows["z"].append(None if j % 3 == 1 else float(j))
            types.append(kind)
            subtypes.append(None if j % 2 else "t")
        index[scenario] += 1
    table = pa.table({**rows, "polyline_type": types, "subtype": subtypes})
    return conform(table, "map")


@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_segmentation_is_identical_on_crafted_maps(use, config):
    both_segmentations(use, crafted_map(), CONFIGS[config])


@pytest.mark.parametrize(
    "column, row, value, message",
    [
        ("x", 3, float("nan"), "non-finite map coordinate"),
        ("point_index", 2, 0, "not ordered by polyline_index"),
        ("polyline_index", 7, 0, "not ordered by polyline_index"),
    ],
)
def test_bad_rows_fall_back_to_the_numpy_error(use, column, row, value, message):
    table = crafted_map()
    values = table.column(column).to_pylist()
    values[row] = value
    table = table.set_column(
        table.schema.get_field_index(column), column, pa.array(values, table.schema.field(column).type)
    )
    for compiled in (True, False):
        use(compiled)
        with pytest.raises(InputError, match=message) as error:
            segments.segment_map(table)
        assert error.value.row == row


def test_features_are_identical_with_masked_steps_and_small_maps(use):
    tables = generate_scenes(4, seed=5, config=SceneConfig.womd())  # about 5 targets per scene
    agents = tables["agents"]
    # Mask a third of the history steps (a split as a perception stack would deliver it).
    rng = np.random.default_rng(0)
    valid = agents.column("valid").to_numpy(zero_copy_only=False) & (rng.random(agents.num_rows) > 0.33)
    tables = {
        **tables,
        "agents": agents.set_column(agents.schema.get_field_index("valid"), "valid", pa.array(valid)),
    }
    for k in (1, 256, None):
        for agent_set in ("targets", "all"):
            config = relative.RelativeMotionConfig(
                k=k, agents=agent_set, segments=segments.segment_config_for("womd")
            )
            use(True)
            fast, fast_drops = relative.relative_motion_tables(tables, config)
            use(False)
            reference, reference_drops = relative.relative_motion_tables(tables, config)
            assert fast.num_rows > 0 and fast_drops == reference_drops
            assert fast.schema == reference.schema
            for name in fast.column_names:
                got, want = fast.column(name), reference.column(name)
                assert got.null_count == want.null_count, name
                if pa.types.is_floating(got.type):
                    assert_same_arrays(
                        got.to_numpy(zero_copy_only=False), want.to_numpy(zero_copy_only=False), name
                    )
                else:
                    assert got.equals(want), name


def test_the_extension_checks_its_buffers():
    fast = kernels.built
    f32 = np.zeros(4, dtype=np.float32)
    with pytest.raises(ValueError, match="buffer"):
        fast.features(
            1,
            2,
            2,
            f32,
            f32,
            np.zeros(2),
            np.zeros(2, np.uint8),
            f32[:2],
            f32[:2],
            f32[:2],
            f32[:2],
            np.zeros(2),
            np.zeros(2, np.uint8),
            f32,
            f32,
            f32,
            f32[:3],
        )
    with pytest.raises(ValueError, match="y: expected"):
        x = np.zeros(3)
        i32 = np.zeros(3, np.int32)
        fast.segment(x, x[:2], None, i32, i32, i32, None, -1.0, 20, 1.0, True, 1e-6, False)


def test_the_environment_can_ask_for_the_numpy_paths():
    import subprocess
    import sys

    code = "from rmpdata.features import kernels; print(kernels.IMPLEMENTATION, kernels.fast is None, kernels.built is None)"
    for wanted, expected in (("numpy", "rmpdata-numpy True False"), ("", "rmpdata-c False False")):
        env = {**os.environ, "RMPDATA_KERNELS": wanted}
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
        assert out.stdout.split() == expected.split()


def test_a_stale_build_is_not_used(monkeypatch, caplog):
    import types

    import rmpdata.features as package

    for layout in (kernels.LAYOUT_VERSION - 1, None):
        stale = types.ModuleType("rmpdata.features._kernels")
        if layout is not None:
            stale.LAYOUT_VERSION = layout
        monkeypatch.setitem(sys.modules, "rmpdata.features._kernels", stale)
        monkeypatch.setattr(package, "_kernels", stale, raising=False)
        with caplog.at_level("WARNING", logger="rmpdata.features.kernels"):
            assert kernels._load() is None
        assert "stale build" in caplog.text
