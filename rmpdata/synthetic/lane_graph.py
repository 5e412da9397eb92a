"""The synthetic network's lane graph: the connectivity the routes use, as ``lane_graph`` rows."""

from __future__ import annotations

import numpy as np

from rmpdata.arrays import AnyArray, IntArray
from rmpdata.dataset import schema
from rmpdata.synthetic.network import _Network

_RELATION_CODE = {name: code for code, name in enumerate(schema.LANE_RELATIONS)}
_SUCCESSOR, _PREDECESSOR = _RELATION_CODE["successor"], _RELATION_CODE["predecessor"]
_LEFT_BOUNDARY, _RIGHT_BOUNDARY = _RELATION_CODE["left_boundary"], _RELATION_CODE["right_boundary"]


def lane_graph_rows(net: _Network, new_index: IntArray) -> dict[str, AnyArray]:
    """The lane graph the routes use, over the emitted polylines (indices in map order).

    ``new_index`` (P,) int64 maps an emitted polyline to its index in the scene's map. A lane emitted in
    pieces links them in order; its last piece links to the first piece of each successor lane (the
    successors the routes choose from, in their order). Predecessors are the same edges reversed (ordinal:
    the order of the predecessor lanes). Each piece's two lane_boundary polylines are its left/right
    boundaries (type: the mark). The network has no lane neighbours, so there are no neighbour rows.

    Returns (R,) arrays, rows sorted by (lane_index, relation, ordinal): ``lane_index``, ``ordinal``,
    ``other_index`` int32, ``relation`` int64 (index into :data:`rmpdata.dataset.schema.LANE_RELATIONS`),
    ``boundary_type`` object (str, or None for lane-lane rows).
    """
    lanes: list[int] = []
    relations: list[int] = []
    ordinals: list[int] = []
    others: list[int] = []
    marks: list[str | None] = []

    def add(lane: int, relation: int, ordinal: int, other: int, mark: str | None = None) -> None:
        lanes.append(lane)
        relations.append(relation)
        ordinals.append(ordinal)
        others.append(other)
        marks.append(mark)

    successors: list[tuple[int, int]] = []  # (piece, next piece) in emission order
    for lane in net.lanes:
        for (centre, _, _), (after, _, _) in zip(lane.pieces[:-1], lane.pieces[1:]):
            successors.append((centre, after))
        for nxt in lane.successors:
            successors.append((lane.pieces[-1][0], net.lanes[nxt].pieces[0][0]))
    count: dict[tuple[int, int], int] = {}
    for a, b in successors:
        add(a, _SUCCESSOR, count.setdefault((a, _SUCCESSOR), 0), b)
        count[(a, _SUCCESSOR)] += 1
    for a, b in sorted(successors, key=lambda edge: (edge[1], int(new_index[edge[0]]))):
        add(b, _PREDECESSOR, count.setdefault((b, _PREDECESSOR), 0), a)
        count[(b, _PREDECESSOR)] += 1
    for lane in net.lanes:
        for centre, left, right in lane.pieces:
            add(centre, _LEFT_BOUNDARY, 0, left, net.polylines[left].subtype)
            add(centre, _RIGHT_BOUNDARY, 0, right, net.polylines[right].subtype)
    lane_index = new_index[np.asarray(lanes, dtype=np.int64)] if lanes else np.zeros(0, np.int64)
    other_index = new_index[np.asarray(others, dtype=np.int64)] if others else np.zeros(0, np.int64)
    relation = np.asarray(relations, dtype=np.int64)
    ordinal = np.asarray(ordinals, dtype=np.int64)
    order = np.lexsort((ordinal, relation, lane_index))
    return {
        "lane_index": lane_index[order].astype(np.int32),
        "relation": relation[order],
        "ordinal": ordinal[order].astype(np.int32),
        "other_index": other_index[order].astype(np.int32),
        "boundary_type": np.asarray(marks, dtype=object)[order] if marks else np.zeros(0, object),
    }
