"""The synthetic generator's lane graph: the connectivity its routes use, valid, and kept by the native writers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest

from rmpdata.converters.argoverse import av2
from rmpdata.converters.argoverse.writers import write_av2_scenarios
from rmpdata.converters.womd import convert as womd
from rmpdata.converters.womd import writer as womd_writer
from rmpdata.dataset.lane_graph import check_lane_graph, graph_figures
from rmpdata.synthetic import SceneConfig, generate_scenes


@pytest.fixture(scope="module")
def scenes() -> dict[str, pa.Table]:
    return generate_scenes(4, seed=3)


def test_graph_is_valid_and_mutual(scenes) -> None:
    problems, figures = check_lane_graph(scenes["lane_graph"], scenes["map"], "synthetic")
    assert problems == []
    assert figures["outside_crop"] == 0 and figures["non_mutual"] == 0 and figures["edges"] > 0
    stats = graph_figures(scenes["map"], scenes["lane_graph"])
    assert stats["successor_edges"] == stats["predecessor_edges"] > stats["lanes"] * 0.9
    # Every lane piece names its two lane_boundary polylines, with their marks as the boundary type.
    boundaries = pl.from_arrow(scenes["lane_graph"]).filter(pl.col("relation").str.ends_with("_boundary"))
    assert boundaries.height == 2 * stats["lanes"]
    lines = pl.from_arrow(scenes["map"]).filter(pl.col("point_index") == 0)
    joined = boundaries.join(
        lines, left_on=["scenario_id", "other_id"], right_on=["scenario_id", "polyline_id"]
    )
    assert joined.height == boundaries.height
    assert (joined["polyline_type"] == "lane_boundary").all()
    assert (joined["boundary_type"] == joined["subtype"]).all()


def _segment_candidates(points: np.ndarray, pid: np.ndarray, x: float, y: float, heading: float) -> set[int]:
    """Lane pieces whose centerline passes within 0.5 m of (x, y) in the direction of ``heading``."""
    same = np.r_[pid[1:] == pid[:-1], False]
    direction = np.r_[points[1:], points[-1:]] - points
    length2 = (direction * direction).sum(axis=1)
    rel = np.array([x, y]) - points
    along = np.clip((rel * direction).sum(axis=1) / np.where(length2 > 0, length2, 1), 0, 1)
    closest = points + along[:, None] * direction
    distance = np.hypot(closest[:, 0] - x, closest[:, 1] - y)
    aligned = np.cos(np.arctan2(direction[:, 1], direction[:, 0]) - heading) > 0.7
    return set(pid[same & aligned & (distance < 0.5)].tolist())


def test_vehicles_drive_along_successor_edges(scenes) -> None:
    lanes = pl.from_arrow(scenes["map"]).filter(pl.col("polyline_type") == "lane_center")
    successors = pl.from_arrow(scenes["lane_graph"]).filter(pl.col("relation") == "successor")
    vehicles = pl.from_arrow(scenes["agents"]).filter(pl.col("valid") & (pl.col("object_type") == "vehicle"))
    followed = broken = 0
    for sid in scenes["scenarios"].column("scenario_id").to_pylist():
        here = lanes.filter(pl.col("scenario_id") == sid)
        points, pid = here.select("x", "y").to_numpy(), here["polyline_index"].to_numpy()
        edges: dict[int, set[int]] = {}
        for row in successors.filter(pl.col("scenario_id") == sid).iter_rows(named=True):
            edges.setdefault(row["lane_index"], set()).add(row["other_index"])
        for _, track in vehicles.filter(pl.col("scenario_id") == sid).group_by("track_index"):
            track = track.sort("step")
            previous: set[int] | None = None
            for x, y, heading in track.select("x", "y", "heading").iter_rows():
                current = _segment_candidates(points, pid, x, y, heading)
                if not current:
                    previous = None
                    continue
                if previous is not None and not previous & current:
                    # The vehicle left every piece it was on: it must have entered one of their successors.
                    reachable = set().union(*(edges.get(p, set()) for p in previous))
                    followed += bool(reachable & current)
                    broken += not reachable & current
                previous = current
    assert followed >= 20 and broken == 0


def test_womd_round_trip_keeps_the_graph(scenes, tmp_path: Path) -> None:
    path = tmp_path / "training.tfrecord-00000-of-00001"
    report = womd_writer.write_womd(scenes, path)
    again = womd.convert_file(path).tables["lane_graph"]
    before = scenes["lane_graph"]
    for column in ("scenario_id", "lane_id", "lane_index", "relation", "ordinal", "other_id", "other_index"):
        assert again.column(column).equals(before.column(column)), column
    # AV2-style marks become the nearest WOMD road line types (reported), as the boundary polylines do.
    assert any(key.startswith("boundary type ") for key in report.mapped)


def test_av2_round_trip_keeps_successors_and_predecessors(tmp_path: Path) -> None:
    tables = generate_scenes(2, seed=5, config=SceneConfig.av2())
    write_av2_scenarios(tables, tmp_path)

    def edges(graph: pa.Table) -> set[tuple]:
        frame = pl.from_arrow(graph).filter(pl.col("relation").is_in(["successor", "predecessor"]))
        return set(frame.select("scenario_id", "lane_id", "relation", "other_id").iter_rows())

    for sid in tables["scenarios"].column("scenario_id").to_pylist():
        again = av2.read_scenario(tmp_path / sid / f"scenario_{sid}.parquet")["lane_graph"]
        mine = tables["lane_graph"].filter(pa.compute.equal(tables["lane_graph"].column("scenario_id"), sid))
        assert edges(again) == edges(mine)
