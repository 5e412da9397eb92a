"""How synthetic scenes look (SceneConfig and its source presets) and the seeding of each scene: every random stream of scene ``index`` comes from ``(seed, index, name)`` through SHA-256, so scenes do not depend on how they are batched."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from rmpdata.dataset import schema

_MPH = 0.44704  # metres per second per mile per hour
_STATE_CODE = {name: code for code, name in enumerate(schema.SIGNAL_STATES)}
_RED = np.array([_STATE_CODE[s] for s in ("stop", "arrow_stop", "flashing_stop")])
_CAUTION = np.array([_STATE_CODE[s] for s in ("caution", "arrow_caution", "flashing_caution")])
_FLOAT32_PI_BELOW = np.nextafter(np.float32(np.pi), np.float32(0.0))  # largest float32 < pi


@dataclass(frozen=True)
class SceneConfig:
    """How synthetic scenes look. Use the presets :meth:`womd`, :meth:`av1`, :meth:`av2` to mimic a source.

    Ranges are inclusive ``(low, high)`` pairs drawn uniformly per scene.
    """

    num_steps: int = 91
    current_step: int = 10
    dt: float = 0.1
    source: str = "synthetic"
    split: str | None = "train"
    city: str | None = "synthetic"
    #: Agents per scene including the sdc, parked cars and static objects.
    num_agents: tuple[int, int] = (60, 80)
    #: At most this many targets (is_target & is_scored) per scene; at least one.
    max_targets: int = 8
    #: Probability that a scene flags two interacting agents as is_interest (else none).
    interest_prob: float = 0.5
    #: Spacing of map polyline points (WOMD: about 0.5 m).
    map_spacing_m: float = 0.5
    #: Lanes longer than this are emitted as consecutive lane pieces (WOMD-like lane segments).
    max_lane_length_m: float = 40.0
    #: Spacing of drivable-area polygon vertices (AV2 areas are coarse).
    drivable_area_spacing_m: float = 2.0
    #: Length of each junction arm beyond its stop line (m).
    arm_length_m: tuple[float, float] = (50.0, 100.0)
    four_way_prob: float = 0.75
    curve_prob: float = 0.4
    bike_lane_prob: float = 0.3
    median_prob: float = 0.25
    left_turn_lane_prob: float = 0.6
    freeway_prob: float = 0.3
    #: Imperfections of non-target, non-sdc tracks (probabilities per track).
    late_start_prob: float = 0.15
    early_end_prob: float = 0.15
    gap_prob: float = 0.15
    #: Probability that a target has a gap or ends early in the *future* (its history stays complete
    #: unless ``target_history_imperfection_prob`` > 0).
    target_future_imperfection_prob: float = 0.05
    target_history_imperfection_prob: float = 0.0

    def __post_init__(self) -> None:
        if self.num_steps < 2:
            raise ValueError(f"SceneConfig: num_steps must be >= 2, got {self.num_steps}")
        if not 0 <= self.current_step < self.num_steps:
            raise ValueError(
                f"SceneConfig: current_step must be in [0, num_steps), got {self.current_step} "
                f"with num_steps {self.num_steps}"
            )
        if not self.dt > 0:
            raise ValueError(f"SceneConfig: dt must be > 0, got {self.dt}")
        low, high = self.num_agents
        if not 2 <= low <= high:
            raise ValueError(f"SceneConfig: num_agents must satisfy 2 <= low <= high, got {self.num_agents}")
        if self.max_targets < 1:
            raise ValueError(f"SceneConfig: max_targets must be >= 1, got {self.max_targets}")
        if not 20.0 <= self.arm_length_m[0] <= self.arm_length_m[1]:
            raise ValueError(
                f"SceneConfig: arm_length_m must satisfy 20 <= low <= high, got {self.arm_length_m}"
            )
        if not self.max_lane_length_m > 0:
            raise ValueError(f"SceneConfig: max_lane_length_m must be > 0, got {self.max_lane_length_m}")
        if not self.map_spacing_m > 0 or not self.drivable_area_spacing_m > 0:
            raise ValueError("SceneConfig: map spacings must be > 0")
        if self.source not in schema.SOURCES:
            raise ValueError(f"SceneConfig: source must be one of {schema.SOURCES}, got {self.source!r}")

    @classmethod
    def womd(cls, **overrides: Any) -> SceneConfig:
        """Waymo Open Motion Dataset layout: 91 steps at 10 Hz, current step 10 (1.1 s history, 8 s future)."""
        return cls(**{"num_steps": 91, "current_step": 10, "dt": 0.1, "split": "training", **overrides})

    @classmethod
    def av1(cls, **overrides: Any) -> SceneConfig:
        """Argoverse 1 layout: 50 steps at 10 Hz, current step 19 (2 s history, 3 s future)."""
        return cls(**{"num_steps": 50, "current_step": 19, "dt": 0.1, "split": "train", **overrides})

    @classmethod
    def av2(cls, **overrides: Any) -> SceneConfig:
        """Argoverse 2 layout: 110 steps at 10 Hz, current step 49 (5 s history, 6 s future)."""
        return cls(**{"num_steps": 110, "current_step": 49, "dt": 0.1, "split": "train", **overrides})


def scenario_id_for(seed: int, index: int) -> str:
    """The scenario id of scene ``index`` under ``seed``: 16 lower-case hex characters (like WOMD ids)."""
    return hashlib.sha256(f"rmpdata.synthetic:{seed}:{index}".encode()).hexdigest()[:16]


def _rng(seed: int, index: int, name: str) -> np.random.Generator:
    """A generator for one named part of one scene, from a stable hash (independent of call chunking)."""
    digest = hashlib.sha256(f"rmpdata.synthetic:{seed}:{index}:{name}".encode()).digest()
    return np.random.default_rng(np.frombuffer(digest, dtype=np.uint32))
