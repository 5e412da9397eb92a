"""The lane graph: building the ``lane_graph`` table, checking it, and reading it as edge arrays.

One ``lane_graph`` row per (scenario, lane, relation, other end, ordinal) (see
:data:`rmpdata.dataset.schema.LANE_GRAPH_SCHEMA` and docs/lane_graph.md): successors, predecessors, left and
right neighbours (edges between two lanes), and the boundary segments of a lane (edges from a lane to a
boundary polyline). Both ends are named by source id (``lane_id``, ``other_id``, as ``map.polyline_id``)
and by ``polyline_index`` (``lane_index``, ``other_index``), so a user builds the graph either with one
join on ids or with no join at all.

- :func:`graph_table`: converters hand their rows (by source id) and the scenario's map; it resolves the
  indices, flags references outside the map's crop, and sorts into the documented row order.
- :func:`lane_graph`: ``rmpdata.lane_graph(ds_or_tables, scenario_id)`` -> :class:`LaneGraph`, adjacency
  as ``(2, E)`` numpy edge arrays with relation codes, ready for torch geometric or plain torch.
- :func:`check_lane_graph` (used by :func:`rmpdata.dataset.validate.validate`) and :func:`graph_figures` (used
  by ``rmpdata stats`` and validate's report).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import Int8Array, Int32Array, IntArray, ObjectArray
from rmpdata.dataset import schema
from rmpdata.errors import RmpdataError

RELATION_CODES: dict[str, int] = {name: code for code, name in enumerate(schema.LANE_RELATIONS)}
#: Relation codes of the edges between two lanes (the ``edge_relation`` values of :class:`LaneGraph`).
SUCCESSOR, PREDECESSOR, LEFT_NEIGHBOR, RIGHT_NEIGHBOR = range(4)
#: Which relation the other end of each lane-lane relation must list back when the source promises it.
MUTUAL: dict[str, str] = {"successor": "predecessor", "predecessor": "successor"}
_OPTIONAL_COLUMNS = (
    "self_start",
    "self_end",
    "other_start",
    "other_end",
    "boundary_type",
    "neighbor_ordinal",
)


def _first_points(map_table: pa.Table) -> pa.Table:
    """One row per polyline of a map table: scenario_id, polyline_id, polyline_index, polyline_type."""
    columns = ["scenario_id", "polyline_id", "polyline_index", "polyline_type"]
    if map_table.num_rows == 0:
        return map_table.select(columns)
    first = pc.equal(map_table.column("point_index"), 0)
    return map_table.filter(first).select(columns)


def _polyline_lookup(map_table: pa.Table) -> dict[tuple[str, str], tuple[int, str]]:
    """``(scenario_id, polyline_id) -> (polyline_index, polyline_type)``; the first polyline of an id wins."""
    first = _first_points(map_table).to_pydict()
    lookup: dict[tuple[str, str], tuple[int, str]] = {}
    for sid, pid, index, kind in zip(
        first["scenario_id"], first["polyline_id"], first["polyline_index"], first["polyline_type"]
    ):
        lookup.setdefault((sid, pid), (index, kind))
    return lookup


def graph_table(
    rows: Mapping[str, Sequence[Any]],
    map_table: pa.Table,
    scenario_ids: Sequence[str],
) -> pa.Table:
    """The ``lane_graph`` table of ``rows`` (by source id), resolved against ``map_table`` and sorted.

    Args:
        rows: columns ``scenario_id``, ``lane_id``, ``relation`` (one of ``LANE_RELATIONS``), ``ordinal``,
            ``other_id`` (all the same length R), optionally the index-range columns, ``boundary_type`` and
            ``neighbor_ordinal`` (nulls where absent), and ``outside_crop`` (bool): True where the converter
            knows the other end exists beyond the crop; without it every other end that is not a polyline
            of the scenario's map is flagged outside the crop.
        map_table: the same scenarios' ``map`` table (gives ``lane_index`` and ``other_index``).
        scenario_ids: the scenarios in table order (rows are sorted in that order).

    Returns:
        The table in the schema and row order of ``lane_graph``.

    Raises:
        ValueError where a row's lane is not a lane_center polyline of its scenario's map, or a relation
        is unknown (a converter bug, not bad input).
    """
    num = len(rows["scenario_id"])
    lookup = _polyline_lookup(map_table)
    order_of = {sid: k for k, sid in enumerate(scenario_ids)}
    lane_index = np.empty(num, dtype=np.int32)
    other_index = np.full(num, -1, dtype=np.int64)
    relation_code = np.empty(num, dtype=np.int64)
    scenario_code = np.empty(num, dtype=np.int64)
    for r, (sid, lane, relation, other) in enumerate(
        zip(rows["scenario_id"], rows["lane_id"], rows["relation"], rows["other_id"])
    ):
        found = lookup.get((sid, lane))
        if found is None or found[1] != "lane_center":
            raise ValueError(
                f"lane_graph: scenario {sid}: lane {lane} is not a lane_center polyline of its map"
            )
        if relation not in RELATION_CODES:
            raise ValueError(f"lane_graph: unknown relation {relation!r}")
        lane_index[r] = found[0]
        relation_code[r] = RELATION_CODES[relation]
        scenario_code[r] = order_of[sid]
        target = lookup.get((sid, other))
        if target is not None:
            other_index[r] = target[0]
    resolved = other_index >= 0
    if "outside_crop" in rows:
        outside = np.asarray(rows["outside_crop"], dtype=bool) & ~resolved
    else:
        outside = ~resolved
    ordinal = np.asarray(rows["ordinal"], dtype=np.int32)
    order = np.lexsort((ordinal, relation_code, lane_index, scenario_code))
    take = pa.array(order)
    columns: dict[str, pa.Array] = {
        "scenario_id": pa.array(rows["scenario_id"], pa.string()).take(take),
        "lane_id": pa.array(rows["lane_id"], pa.string()).take(take),
        "lane_index": pa.array(lane_index[order]),
        "relation": pa.array(rows["relation"], pa.string()).take(take),
        "ordinal": pa.array(ordinal[order]),
        "other_id": pa.array(rows["other_id"], pa.string()).take(take),
        "other_index": pa.array(other_index[order].astype(np.int32), mask=~resolved[order]),
        "outside_crop": pa.array(outside[order]),
    }
    for name in _OPTIONAL_COLUMNS:
        if name in rows:
            field = schema.LANE_GRAPH_SCHEMA.field(name)
            columns[name] = pa.array(rows[name], type=field.type).take(take)
    return schema.conform(pa.table(columns), "lane_graph")


@dataclass(frozen=True)
class LaneGraph:
    """The lane graph of one scenario as numpy arrays (N lanes, E edges).

    Nodes are the scenario's lane_center polylines in map order. ``edge_index[0]`` is the lane a row
    belongs to, ``edge_index[1]`` the other lane, both node numbers 0..N-1 (as torch geometric's
    ``edge_index``); ``edge_relation`` is the code of each edge (0 successor, 1 predecessor, 2 left
    neighbour, 3 right neighbour: :data:`rmpdata.dataset.schema.LANE_EDGE_RELATIONS`). Edges to lanes outside the
    map's crop have no node and are left out (``num_outside_crop`` counts them).
    """

    scenario_id: str
    lane_ids: ObjectArray  # (N,) object (str): map.polyline_id of each node
    polyline_index: Int32Array  # (N,) int32: map.polyline_index of each node
    edge_index: IntArray  # (2, E) int64 node numbers
    edge_relation: Int8Array  # (E,) int8 relation codes
    num_outside_crop: int
    relations: tuple[str, ...] = schema.LANE_EDGE_RELATIONS

    def edges(self, relation: str) -> IntArray:
        """The ``(2, E_r)`` int64 edges (node numbers) of one relation (``"successor"``, ...)."""
        return self.edge_index[:, self.edge_relation == self.relations.index(relation)]


def _scenario_tables(source: Any, scenario_id: str) -> tuple[pa.Table, pa.Table]:
    """The map and lane_graph rows of one scenario from a dataset (path) or a dict of tables."""
    if isinstance(source, Mapping):
        if "lane_graph" not in source:
            raise RmpdataError("no lane_graph table given (tables: " + ", ".join(sorted(source)) + ")")
        map_table, graph = source["map"], source["lane_graph"]
        return (
            map_table.filter(pc.equal(map_table.column("scenario_id"), scenario_id)),
            graph.filter(pc.equal(graph.column("scenario_id"), scenario_id)),
        )
    import polars as pl

    from rmpdata.dataset import open_dataset

    dataset = open_dataset(source)
    if not dataset.has_table("lane_graph"):
        version = dataset.manifest.get("schema_version")
        raise RmpdataError(
            f"{dataset.path}: dataset has no lane_graph table (schema version {version}); "
            "convert the source again with this release to get it"
        )
    wanted = pl.col("scenario_id") == scenario_id
    map_table = (
        dataset.map.filter(wanted & (pl.col("point_index") == 0))
        .select("scenario_id", "polyline_id", "polyline_index", "point_index", "polyline_type")
        .collect()
        .to_arrow()
    )
    graph = dataset.lazy("lane_graph").filter(wanted).collect().to_arrow()
    return map_table, graph


def lane_graph(source: Any, scenario_id: str) -> LaneGraph:
    """The lane graph of scenario ``scenario_id`` as edge arrays (see :class:`LaneGraph`).

    Args:
        source: a :class:`rmpdata.Dataset`, a dataset path, or a dict of Arrow tables with ``map`` and
            ``lane_graph`` (e.g. the tables of a converter or of ``Dataset.read_part``).
        scenario_id: the scenario.

    Raises:
        RmpdataError when the dataset has no lane_graph table or the scenario is not in it.
    """
    map_table, graph = _scenario_tables(source, scenario_id)
    first = _first_points(map_table)
    is_lane = pc.equal(first.column("polyline_type"), "lane_center")
    lanes = first.filter(is_lane)
    if first.num_rows == 0:
        raise RmpdataError(f"scenario {scenario_id} is not in the dataset (no map rows)")
    polyline_index = lanes.column("polyline_index").to_numpy(zero_copy_only=False).astype(np.int32)
    lane_ids = np.array(lanes.column("polyline_id").to_pylist(), dtype=object)
    node_of = np.full(int(first.column("polyline_index").to_numpy().max()) + 1, -1, dtype=np.int64)
    node_of[polyline_index] = np.arange(polyline_index.size)
    relation = graph.column("relation").to_pylist()
    code = np.array([RELATION_CODES[r] for r in relation], dtype=np.int64)
    is_edge = code < len(schema.LANE_EDGE_RELATIONS)
    other = graph.column("other_index").to_numpy(zero_copy_only=False)
    resolved = ~np.isnan(other.astype(np.float64)) if other.dtype.kind == "f" else np.ones(other.size, bool)
    outside = graph.column("outside_crop").to_numpy(zero_copy_only=False).astype(bool)
    keep = is_edge & resolved & ~outside
    source_node = node_of[graph.column("lane_index").to_numpy(zero_copy_only=False)[keep].astype(np.int64)]
    target_node = node_of[other[keep].astype(np.int64)]
    return LaneGraph(
        scenario_id=scenario_id,
        lane_ids=lane_ids,
        polyline_index=polyline_index,
        edge_index=np.stack([source_node, target_node]).astype(np.int64),
        edge_relation=code[keep].astype(np.int8),
        num_outside_crop=int((is_edge & outside).sum()),
    )


def _keys(scenario: Sequence[str], first: Sequence[Any], second: Sequence[Any]) -> set[tuple[str, str, str]]:
    return set(zip(scenario, map(str, first), map(str, second)))


def check_lane_graph(graph: pa.Table, map_table: pa.Table, rel: str) -> tuple[list[str], dict[str, int]]:
    """Problems of one part's ``lane_graph`` against its ``map``, and figures to report (not failures).

    Problems: a lane that is not a lane_center polyline of the scenario with that id, an unknown relation,
    an ``other_index`` that is not the polyline named ``other_id`` (or, for an edge, not a lane), a null
    ``other_index`` without ``outside_crop``, ``outside_crop`` on an id the map holds, rows out of the
    documented order. Figures: ``edges``, ``outside_crop``, and ``non_mutual``: successor/predecessor
    edges between two lanes of the map whose other end does not list the reverse relation (sources
    promise it; the real data breaks it now and then, so it is reported, not failed).
    """
    problems: list[str] = []
    figures = {"rows": graph.num_rows, "edges": 0, "outside_crop": 0, "non_mutual": 0}
    if graph.num_rows == 0:
        return problems, figures
    lookup = _polyline_lookup(map_table)
    g = graph.to_pydict()
    codes = []
    for r, (sid, lane, lane_index, relation) in enumerate(
        zip(g["scenario_id"], g["lane_id"], g["lane_index"], g["relation"])
    ):
        found = lookup.get((sid, lane))
        if found is None or found[0] != lane_index or found[1] != "lane_center":
            problems.append(
                f"{rel}: table lane_graph, scenario {sid}, column lane_index: row {r}: lane {lane} (index "
                f"{lane_index}) is not a lane_center polyline of the scenario's map with that id"
            )
        if relation not in RELATION_CODES:
            problems.append(f"{rel}: table lane_graph, scenario {sid}, column relation: unknown {relation!r}")
            codes.append(-1)
            continue
        codes.append(RELATION_CODES[relation])
        other, other_index, outside = g["other_id"][r], g["other_index"][r], g["outside_crop"][r]
        target = lookup.get((sid, other))
        is_edge = RELATION_CODES[relation] < len(schema.LANE_EDGE_RELATIONS)
        if other_index is None:
            if not outside:
                problems.append(
                    f"{rel}: table lane_graph, scenario {sid}, column other_index: lane {lane} {relation} "
                    f"{other} does not resolve to a polyline of the scenario and is not flagged outside_crop"
                )
            elif target is not None:
                problems.append(
                    f"{rel}: table lane_graph, scenario {sid}, column outside_crop: lane {lane} {relation} "
                    f"{other} is flagged outside the crop but the map holds it"
                )
            figures["outside_crop"] += int(is_edge)
        elif target is None or target[0] != other_index or (is_edge and target[1] != "lane_center"):
            problems.append(
                f"{rel}: table lane_graph, scenario {sid}, column other_index: lane {lane} {relation} {other}: "
                f"index {other_index} is not {'the lane' if is_edge else 'the polyline'} with that id"
            )
        if len(problems) >= 20:
            return problems, figures
    scen_code = {sid: k for k, sid in enumerate(dict.fromkeys(g["scenario_id"]))}
    key = np.stack(
        [
            np.array([scen_code[s] for s in g["scenario_id"]]),
            np.asarray(g["lane_index"], dtype=np.int64),
            np.asarray(codes),
            np.asarray(g["ordinal"], dtype=np.int64),
        ]
    )
    step = np.diff(key, axis=1)
    # Lexicographic order: the first non-zero difference of each adjacent pair must be positive.
    first_nonzero = np.argmax(step != 0, axis=0)
    leading = step[first_nonzero, np.arange(step.shape[1])]
    bad = np.flatnonzero(leading <= 0)
    if bad.size:
        problems.append(
            f"{rel}: table lane_graph, scenario {g['scenario_id'][bad[0] + 1]}, column ordinal: rows are not in "
            f"(lane_index, relation, ordinal) order or repeat a key (row {bad[0] + 1})"
        )
    edge_rows = [r for r, c in enumerate(codes) if 0 <= c < len(schema.LANE_EDGE_RELATIONS)]
    figures["edges"] = len(edge_rows)
    listed = _keys(
        [g["scenario_id"][r] + "\x1f" + g["relation"][r] for r in edge_rows],
        [g["lane_id"][r] for r in edge_rows],
        [g["other_id"][r] for r in edge_rows],
    )
    for r in edge_rows:
        relation = g["relation"][r]
        if relation not in MUTUAL or g["other_index"][r] is None:
            continue
        reverse = (g["scenario_id"][r] + "\x1f" + MUTUAL[relation], g["other_id"][r], g["lane_id"][r])
        if reverse not in listed:
            figures["non_mutual"] += 1
    return problems, figures


def graph_figures(map_table: pa.Table, graph: pa.Table) -> dict[str, float]:
    """Lane-graph figures of a set of scenarios: lanes, edges, out-degree, components, edges leaving the crop.

    Edges are counted per relation; the mean out-degree is of successor edges; components are those of the
    undirected graph of all lane-lane edges inside the crop, per scenario (an isolated lane is a component).
    """
    first = _first_points(map_table)
    lanes = first.filter(pc.equal(first.column("polyline_type"), "lane_center"))
    num_lanes = lanes.num_rows
    g = graph.to_pydict() if graph.num_rows else {name: [] for name in graph.column_names}
    figures: dict[str, float] = {"lanes": num_lanes}
    for relation in schema.LANE_EDGE_RELATIONS:
        figures[f"{relation}_edges"] = sum(1 for r in g.get("relation", []) if r == relation)
    figures["mean_successor_out_degree"] = figures["successor_edges"] / num_lanes if num_lanes else 0.0
    # Union-find over node keys (scenario, polyline_index).
    node = {
        key: k
        for k, key in enumerate(
            zip(lanes.column("scenario_id").to_pylist(), lanes.column("polyline_index").to_pylist())
        )
    }
    parent = np.arange(len(node))

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = int(parent[k])
        return k

    outside = 0
    for sid, relation, lane_index, other_index, flagged in zip(
        g.get("scenario_id", []),
        g.get("relation", []),
        g.get("lane_index", []),
        g.get("other_index", []),
        g.get("outside_crop", []),
    ):
        if relation not in schema.LANE_EDGE_RELATIONS:
            continue
        if flagged or other_index is None:
            outside += 1
            continue
        a, b = node.get((sid, lane_index)), node.get((sid, other_index))
        if a is not None and b is not None:
            ra, rb = root(a), root(b)
            if ra != rb:
                parent[ra] = rb
    figures["components"] = len({root(k) for k in range(len(node))})
    figures["edges_outside_crop"] = outside
    return figures


def dataset_graph_figures(dataset: Any) -> dict[str, float] | None:
    """:func:`graph_figures` of a whole dataset (one part in memory at a time); None without a lane graph."""
    from rmpdata.dataset import open_dataset

    dataset = open_dataset(dataset)
    if not dataset.has_table("lane_graph"):
        return None
    columns = {"map": ["scenario_id", "polyline_id", "polyline_index", "point_index", "polyline_type"]}
    total: dict[str, float] = {}
    for part in dataset.parts:
        tables = dataset.read_part(part, ["map", "lane_graph"], columns=columns)
        for key, value in graph_figures(tables["map"], tables["lane_graph"]).items():
            total[key] = total.get(key, 0) + value
    lanes = total.get("lanes", 0)
    total["mean_successor_out_degree"] = total.get("successor_edges", 0) / lanes if lanes else 0.0
    return total
