"""No leaks: nothing a split does not observe may reach an observed cell of it, or its relative motion.

The property: change every *unobserved* state of a parent (every future step, and every history step
the split drops) and run convert and mask again with the same seed; every observed cell of the split
(``valid`` history rows, all state columns), its completeness statistics and every relative-motion row
are bit-identical. On the real
AV1, AV2 and WOMD samples (through the project's native writers and converters) and on synthetic
scenes, for rmp70, late detection, occlusion, id switches and noise.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pytest

from rmpdata import kinematics
from rmpdata.converters import convert
from rmpdata.converters.argoverse.writers import write_av1_sequences, write_av2_scenarios
from rmpdata.converters.womd.writer import write_womd
from rmpdata.dataset import open_dataset
from rmpdata.errors import InputError
from rmpdata.features.relative import RelativeMotionConfig, relative_motion_tables
from rmpdata.kinematics import Rederive
from rmpdata.masking import load_preset, mask_dataset
from rmpdata.masking.config import Pipeline
from rmpdata.masking.split import corrupt_part
from rmpdata.stats.completeness import agent_completeness
from rmpdata.synthetic import SceneConfig, generate_scenes
from tests.sample_data import sample_path

STATE_COLUMNS = ("x", "y", "z", "heading", "vx", "vy", "length", "width", "height")
ID_SWITCH = {"name": "id-switch", "generators": [{"name": "id_switch", "probability": 0.6}]}
#: Noise on positions, heading and velocity, with some steps dropped so that differences have gaps.
NOISE = {
    "name": "noise",
    "generators": [
        {"name": "random_steps", "ratio": 0.3},
        {"name": "noise", "kind": "gaussian", "position_std": 0.2, "heading_std": 0.05, "velocity_std": 0.3},
    ],
}


def pipeline(name: str, kinematics_mode: str = "keep") -> Pipeline:
    """The pipelines of the property: the presets, an id-switch and a noise pipeline."""
    base = {"id-switch": ID_SWITCH, "noise": NOISE}.get(name)
    spec = dict(base) if base is not None else load_preset(name).to_json()
    spec["kinematics"] = kinematics_mode
    return Pipeline.from_dict(spec)


PIPELINES = ("rmp70", "late-detection", "occlusion", "id-switch", "noise")


# ------------------------------------------------------------------------------------ comparison


def _float_bits(column: pa.ChunkedArray | pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """(values as unsigned bit patterns with 0 under nulls, null mask) of a float column."""
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    nulls = array.is_null().to_numpy(zero_copy_only=False)
    values = array.fill_null(0).to_numpy(zero_copy_only=False)
    width = {4: np.uint32, 8: np.uint64}[values.dtype.itemsize]
    return np.where(nulls, 0, values.view(width)), nulls


def assert_bit_identical(a: pa.Table, b: pa.Table, what: str) -> None:
    """Every column of ``a`` and ``b`` equal, floats bit for bit (and null for null)."""
    assert a.column_names == b.column_names, what
    assert a.num_rows == b.num_rows, f"{what}: {a.num_rows} rows vs {b.num_rows}"
    for name in a.column_names:
        if pa.types.is_floating(a.schema.field(name).type):
            (va, na), (vb, nb) = _float_bits(a.column(name)), _float_bits(b.column(name))
            bad = (va != vb) | (na != nb)
            assert not bad.any(), (
                f"{what}: column {name} differs at {int(bad.sum())} row(s), first {np.argmax(bad)}"
            )
        else:
            assert a.column(name).equals(b.column(name)), f"{what}: column {name} differs"


def observed_cells(scenarios: pa.Table, agents: pa.Table) -> pa.Table:
    """The split's observed cells: rows with ``valid`` at steps <= current step, ids and states."""
    current = pl.from_arrow(scenarios.select(["scenario_id", "current_step"]))
    frame = pl.from_arrow(agents).join(current, on="scenario_id", how="left", maintain_order="left")
    rows = frame.filter(pl.col("valid") & (pl.col("step") <= pl.col("current_step")))
    return rows.select("scenario_id", "track_id", "track_index", "step", *STATE_COLUMNS).to_arrow()


def history_validity(scenarios: pa.Table, agents: pa.Table) -> pa.Table:
    """Which history cells are observed, for every track of the split (the mask itself)."""
    current = pl.from_arrow(scenarios.select(["scenario_id", "current_step"]))
    frame = pl.from_arrow(agents).join(current, on="scenario_id", how="left", maintain_order="left")
    return (
        frame.filter(pl.col("step") <= pl.col("current_step"))
        .select("scenario_id", "track_id", "step", "valid")
        .to_arrow()
    )


def assert_no_leak(
    split_a: Mapping[str, pa.Table], split_b: Mapping[str, pa.Table], map_table: pa.Table, what: str
) -> None:
    """The observed cells, the mask, completeness stats and relative-motion rows of two splits are
    bit-identical."""
    assert_bit_identical(
        history_validity(split_a["scenarios"], split_a["agents"]),
        history_validity(split_b["scenarios"], split_b["agents"]),
        f"{what}: the mask",
    )
    cells_a = observed_cells(split_a["scenarios"], split_a["agents"])
    assert cells_a.num_rows > 0, f"{what}: nothing observed"
    assert_bit_identical(
        cells_a, observed_cells(split_b["scenarios"], split_b["agents"]), f"{what}: observed"
    )
    completeness = [
        agent_completeness(
            pl.from_arrow(split["agents"]).lazy(),
            pl.from_arrow(split["scenarios"]).lazy(),
            max_history_steps=max(split["scenarios"].column("current_step").to_pylist()) + 1,
            ordered=True,
        )
        .collect()
        .to_arrow()
        for split in (split_a, split_b)
    ]
    assert_bit_identical(*completeness, f"{what}: completeness stats")
    config = RelativeMotionConfig(k=16)
    rel_a, _ = relative_motion_tables({**split_a, "map": map_table}, config)
    rel_b, _ = relative_motion_tables({**split_b, "map": map_table}, config)
    if map_table.num_rows:
        assert rel_a.num_rows > 0, f"{what}: no relative-motion rows to compare"
    assert_bit_identical(rel_a, rel_b, f"{what}: relative motion")


def unobserved_rows(parent: pa.Table, scenarios: pa.Table, split: pa.Table) -> np.ndarray:
    """(R,) bool over the parent's agents rows: valid states the split does not observe.

    A fragment (``<id>~<s>``) observes its source agent's states, so cells are matched on
    ``gt_track_id`` (the parent's id).
    """
    current = pl.from_arrow(scenarios.select(["scenario_id", "current_step"]))
    seen = (
        pl.from_arrow(split)
        .join(current, on="scenario_id", how="left")
        .filter(pl.col("valid") & (pl.col("step") <= pl.col("current_step")))
        .select("scenario_id", pl.col("gt_track_id").alias("track_id"), "step", pl.lit(True).alias("seen"))
    )
    frame = pl.from_arrow(parent.select(["scenario_id", "track_id", "step", "valid"]))
    joined = frame.join(seen, on=["scenario_id", "track_id", "step"], how="left", maintain_order="left")
    return (joined["valid"] & joined["seen"].is_null()).to_numpy()


def perturbed(agents: pa.Table, rows: np.ndarray, columns: tuple[str, ...]) -> pa.Table:
    """``agents`` with ``columns`` changed (by amounts that differ per row) on ``rows``."""
    assert rows.any(), "nothing to perturb"
    out = agents
    wiggle = 0.3 + 0.7 * np.sin(np.arange(agents.num_rows) * 1.7) ** 2  # never 0
    for offset, name in enumerate(columns):
        column = agents.column(name).combine_chunks()
        values = column.to_numpy(zero_copy_only=False).astype(np.float64)
        values = np.where(rows, values + (offset + 1) * wiggle, values)
        array = pa.array(values, mask=column.is_null().to_numpy(zero_copy_only=False)).cast(column.type)
        out = out.set_column(out.schema.get_field_index(name), name, array)
    return out


# ------------------------------------------------------------------------------ synthetic scenes


@pytest.mark.parametrize("preset", ["womd", "av1"])
@pytest.mark.parametrize("mode", ["keep", "rederive"])
@pytest.mark.parametrize("name", PIPELINES)
def test_synthetic_split_observes_nothing_it_hides(preset: str, mode: str, name: str) -> None:
    config = SceneConfig.womd() if preset == "womd" else SceneConfig.av1()
    tables = generate_scenes(3, seed=4, config=config)
    pipe = pipeline(name, mode)
    rederive = Rederive(kinematics.DERIVED_COLUMNS, mode=mode) if mode == "rederive" else Rederive()
    split_a, _ = corrupt_part(tables, pipe, 9, rederive=rederive)
    rows = unobserved_rows(tables["agents"], tables["scenarios"], split_a["agents"])
    changed = {**tables, "agents": perturbed(tables["agents"], rows, ("x", "y", "heading", "vx", "vy"))}
    split_b, _ = corrupt_part(changed, pipe, 9, rederive=rederive)
    assert_no_leak(split_a, split_b, tables["map"], f"synthetic {preset} {name} {mode}")


def _oracle_velocity(x: list[float], y: list[float], t: list[float], valid: list[bool], i: int) -> tuple:
    """The rule, step by step: (vx, vy) at history step ``i`` from observed neighbours only, or None."""
    prev_ok = i > 0 and valid[i - 1]
    next_ok = i + 1 < len(valid) and valid[i + 1]
    if not (prev_ok or next_ok):
        return None
    a = i - 1 if prev_ok else i
    b = i + 1 if next_ok else i
    return ((x[b] - x[a]) / (t[b] - t[a]), (y[b] - y[a]) / (t[b] - t[a]))


@pytest.mark.parametrize("name", ["rmp70", "noise", "id-switch"])
def test_rederived_velocity_uses_observed_history_only(name: str) -> None:
    """Observed velocities of a split follow the rule on its observed (noisy) positions; gt_* stays."""
    tables = generate_scenes(2, seed=1, config=SceneConfig.av1())
    rederive = Rederive(kinematics.DERIVED_COLUMNS, mode="rederive")
    split, _ = corrupt_part(tables, pipeline(name, "rederive"), 3, rederive=rederive)
    agents = pl.from_arrow(split["agents"])
    current = int(tables["scenarios"].column("current_step")[0].as_py())
    stamps = {r["scenario_id"]: r["timestamps_s"] for r in tables["scenarios"].to_pylist()}
    parent = pl.from_arrow(tables["agents"])
    originals = agents.filter(~pl.col("track_id").str.contains("~"))
    for column in ("heading", "vx", "vy"):
        assert originals[f"gt_{column}"].equals(parent[column]), f"gt_{column} must keep the parent's values"
    checked = lone = 0
    for (scenario, _), track in agents.group_by(["scenario_id", "track_id"], maintain_order=True):
        track = track.sort("step").head(current + 1)
        x, y, valid = track["x"].to_list(), track["y"].to_list(), track["valid"].to_list()
        vx, vy, heading = track["vx"].to_list(), track["vy"].to_list(), track["heading"].to_list()
        t = stamps[scenario][: current + 1]
        for i in range(current + 1):
            if not valid[i]:
                assert vx[i] is None and heading[i] is None
                continue
            expected = _oracle_velocity(x, y, t, valid, i)
            if expected is None:
                lone += 1
                assert vx[i] is None and vy[i] is None and heading[i] == 0.0
            else:
                checked += 1
                assert vx[i] == pytest.approx(expected[0], rel=1e-6, abs=1e-5)
                assert vy[i] == pytest.approx(expected[1], rel=1e-6, abs=1e-5)
    assert checked > 50 and lone > 0


# ------------------------------------------------------------------------------ real samples


def _read_all(path: Path) -> dict[str, pa.Table]:
    dataset = open_dataset(path)
    names = [n for n in ("scenarios", "agents", "map") if dataset.has_table(n)]
    parts = [dataset.read_part(part, names) for part in dataset.parts]
    return {n: pa.concat_tables([p[n] for p in parts]) for n in names}


def _round_trip(
    tables: Mapping[str, pa.Table],
    root: Path,
    source: str,
    write: Callable[[Mapping[str, pa.Table], Path], Any],
    options: dict[str, Any] | None = None,
) -> Path:
    """Write ``tables`` in the source's native format with the project's writer, convert them back."""
    native = root / "native"
    native.mkdir(parents=True)
    write(tables, native)
    out = root / "dataset"
    summary = convert(source, [str(native)], str(out), options=options, progress=False)
    assert summary.ok
    return out


def _mask(parent: Path, out: Path, pipe: Pipeline) -> dict[str, pa.Table]:
    mask_dataset(parent, out, config=pipe, seed=7, progress=False)
    return _read_all(out)


def _property_on_real(
    tmp_path: Path,
    native_inputs: list[str],
    source: str,
    write: Callable[[Mapping[str, pa.Table], Path], Any],
    columns: tuple[str, ...],
    name: str,
    mode: str,
) -> None:
    original = tmp_path / "original"
    assert convert(source, native_inputs, str(original), progress=False).ok
    tables = _read_all(original)
    pipe = pipeline(name, mode)
    # Round trip through the native writer on both sides, so only the perturbation differs.
    dataset_a = _round_trip(tables, tmp_path / "a", source, write)
    split_a = _mask(dataset_a, tmp_path / "split-a", pipe)
    parent_a = _read_all(dataset_a)
    rows = unobserved_rows(parent_a["agents"], parent_a["scenarios"], split_a["agents"])
    changed = {**parent_a, "agents": perturbed(parent_a["agents"], rows, columns)}
    dataset_b = _round_trip(changed, tmp_path / "b", source, write)
    # The perturbation reached the parent (the future at least): the property is not vacuous.
    assert not pl.from_arrow(_read_all(dataset_b)["agents"]).equals(pl.from_arrow(parent_a["agents"]))
    split_b = _mask(dataset_b, tmp_path / "split-b", pipe)
    assert_no_leak(split_a, split_b, parent_a.get("map", tables["map"]), f"{source} {name} {mode}")


@pytest.mark.parametrize("name", PIPELINES)
def test_av1_split_observes_nothing_it_hides(shared_data: Path, tmp_path: Path, name: str) -> None:
    folder = sample_path(shared_data, "av1")
    files = [str(folder / f"{n}.csv") for n in range(1, 61) if (folder / f"{n}.csv").exists()]
    _property_on_real(tmp_path, files, "av1", write_av1_sequences, ("x", "y"), name, "keep")


@pytest.mark.parametrize("mode", ["keep", "rederive"])
@pytest.mark.parametrize("name", PIPELINES)
def test_av2_split_observes_nothing_it_hides(shared_data: Path, tmp_path: Path, name: str, mode: str) -> None:
    folder = sample_path(shared_data, "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151")
    _property_on_real(
        tmp_path, [str(folder)], "av2", write_av2_scenarios, ("x", "y", "heading", "vx", "vy"), name, mode
    )


@pytest.mark.parametrize("mode", ["keep", "rederive"])
@pytest.mark.parametrize("name", PIPELINES)
def test_womd_split_observes_nothing_it_hides(
    shared_data: Path, tmp_path: Path, name: str, mode: str
) -> None:
    record = sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord")

    def write(tables: Mapping[str, pa.Table], folder: Path) -> None:
        write_womd(dict(tables), folder / "scenario.tfrecord")

    _property_on_real(tmp_path, [str(record)], "womd", write, ("x", "y", "heading", "vx", "vy"), name, mode)


def test_av1_history_of_the_dataset_ignores_the_future(shared_data: Path, tmp_path: Path) -> None:
    """The converter alone: changing every future position leaves every history cell bit-identical."""
    folder = sample_path(shared_data, "av1")
    files = [str(folder / f"{n}.csv") for n in range(1, 41) if (folder / f"{n}.csv").exists()]
    assert convert("av1", files, str(tmp_path / "original"), progress=False).ok
    tables = _read_all(tmp_path / "original")
    dataset_a = _round_trip(tables, tmp_path / "a", "av1", write_av1_sequences)
    parent_a = _read_all(dataset_a)
    future = pl.from_arrow(parent_a["agents"])["step"].to_numpy() > 19
    changed = {**parent_a, "agents": perturbed(parent_a["agents"], future, ("x", "y"))}
    parent_b = _read_all(_round_trip(changed, tmp_path / "b", "av1", write_av1_sequences))
    assert_bit_identical(
        observed_cells(parent_a["scenarios"], parent_a["agents"]),
        observed_cells(parent_b["scenarios"], parent_b["agents"]),
        "av1 history",
    )


def test_rederive_without_timestamps_is_a_clear_error() -> None:
    tables = generate_scenes(1, seed=2, config=SceneConfig.av1())
    scenarios = tables["scenarios"]
    index = scenarios.schema.get_field_index("timestamps_s")
    no_times = scenarios.set_column(
        index, scenarios.schema.field(index), pa.nulls(scenarios.num_rows, scenarios.schema.field(index).type)
    )
    rederive = Rederive(kinematics.DERIVED_COLUMNS, mode="rederive")
    with pytest.raises(InputError, match="cannot re-derive kinematics: a scenario has no timestamps_s"):
        corrupt_part(
            {**tables, "scenarios": no_times}, pipeline("rmp70"), 1, where="part-x", rederive=rederive
        )
