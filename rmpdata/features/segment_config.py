"""How map polylines are cut into segments (:class:`SegmentConfig`) and the default for each source.

:mod:`rmpdata.features.segments` applies it (its docstring gives the rules); the config is recorded in
the manifests of the stages that segment maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rmpdata.dataset.schema import POLYGON_TYPES, POLYLINE_TYPES


@dataclass(frozen=True)
class SegmentConfig:
    """How polylines are cut into segments.

    Attributes:
        max_points: at most this many points per segment (P, MTR uses 20).
        max_gap_m: a segment never spans two consecutive points more than this far apart (G, metres).
        balance_chunks: cut a run of ``n`` points into ``ceil(n / P)`` near-equal segments (True) or
            greedily into ``P, P, ..., rest`` (False).
        densify_m: when set, first interpolate points so that no edge of a polyline is longer than this
            (metres); ``None`` uses the map's points as they are.
        densify_types: the polyline types densified (``None``: every type).
    """

    max_points: int = 20
    max_gap_m: float = 1.0
    balance_chunks: bool = True
    densify_m: float | None = None
    densify_types: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if int(self.max_points) != self.max_points or self.max_points < 1:
            raise ValueError(f"max_points must be a positive integer, got {self.max_points!r}")
        if not np.isfinite(self.max_gap_m) or self.max_gap_m <= 0:
            raise ValueError(f"max_gap_m must be a positive number of metres, got {self.max_gap_m!r}")
        if self.densify_m is not None and not (np.isfinite(self.densify_m) and self.densify_m > 0):
            raise ValueError(f"densify_m must be a positive number of metres or None, got {self.densify_m!r}")
        if self.densify_types is not None:
            unknown = sorted(set(self.densify_types) - set(POLYLINE_TYPES))
            if unknown:
                raise ValueError(f"densify_types: unknown polyline type(s) {', '.join(unknown)}")
            object.__setattr__(self, "densify_types", tuple(sorted(set(self.densify_types))))

    def as_dict(self) -> dict[str, object]:
        """JSON-able form (for manifests)."""
        return {
            "max_points": int(self.max_points),
            "max_gap_m": float(self.max_gap_m),
            "balance_chunks": bool(self.balance_chunks),
            "densify_m": None if self.densify_m is None else float(self.densify_m),
            "densify_types": None if self.densify_types is None else list(self.densify_types),
        }


#: Sources whose polylines are sparse vertex lists and get densified by default (see the module docstring).
SPARSE_POLYLINE_SOURCES: frozenset[str] = frozenset({"av1", "av2"})


#: Spacing used for them: WOMD's own map sampling.
DEFAULT_DENSIFY_M = 0.5


def segment_config_for(source: str, **overrides: object) -> SegmentConfig:
    """The default segmentation for a dataset ``source`` (``womd``, ``av1``, ``av2``, ``synthetic``).

    P = 20 points and G = 1 m everywhere; Argoverse maps are first densified to 0.5 m, and so are the
    polygons (stored as bare corners) of the other sources. ``overrides`` replace any field.
    """
    types = None if source in SPARSE_POLYLINE_SOURCES else tuple(sorted(POLYGON_TYPES))
    fields: dict[str, object] = {"densify_m": DEFAULT_DENSIFY_M, "densify_types": types, **overrides}
    return SegmentConfig(**fields)  # type: ignore[arg-type]
