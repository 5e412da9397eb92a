"""The trainer's data interface: a torch ``Dataset`` over a dataset or a split, one sample per agent.

A sample is one agent (the *target* of the sample) in its own frame: origin at its last observed
position at or before ``current_step``, x axis along its heading there. Only what is *observed*
(``valid`` and the state columns) enters the inputs; the ground truth (a split's ``gt_*`` columns, or
the dataset itself when it is clean) only enters the targets. Per sample (``T_p`` = current_step + 1
history steps, ``T_f`` future steps, ``n_a <= N_a`` agents, ``n_l <= N_l`` segments, ``P`` points per
segment):

==========================  ===================  ==============================================================
key                         shape                what
==========================  ===================  ==============================================================
``agents``                  (n_a, T_p, F1)       :data:`AGENT_FEATURES` + type one-hot + length, width + step
                                                 one-hot; the target first, then the nearest other agents
``agent_step_valid``        (n_a, T_p) bool      the state is observed
``agent_position``          (n_a, 2)             last observed position (sinusoidal encoding of the token)
``map``                     (n_l, P, F2)         :data:`MAP_FEATURES` + polyline-type one-hot (``rmpdata.segments``)
``map_point_valid``         (n_l, P) bool        real point (segments have 1..P points)
``map_position``            (n_l, 2)             segment centre
``relative``                (n_l, T_p, F3)       :data:`RELATIVE_FEATURES`: the target's relative motion to each
                                                 segment (``rmpdata.relative``, from the observed states)
``relative_valid``          (n_l, T_p) bool      the target was observed at the step
``future`` / ``future_valid``  (T_f, 2) / (T_f,)  the target's true future, metres, agent frame
``history`` / ``history_valid``  (n_a, T_p, 4)    true history of every agent (x, y, vx, vy): recovery targets
``sample_valid``            () bool              the target has an observed reference state (else no loss)
``origin``, ``rotation``    (2,), () float64     world position and heading of the frame (for predictions)
==========================  ===================  ==============================================================

Positions are metres, velocities m/s, accelerations m/s^2, all in the agent frame; headings are wrapped
to [-pi, pi) here (WOMD stores some outside). :func:`collate` pads ``n_a``/``n_l`` to the batch's largest
and adds ``agent_mask`` (B, N_a) and ``map_mask`` (B, N_l).

On-the-fly corruption: on a clean dataset, a masking pipeline (default ``rmp70``) is applied to every part
with a seed made from ``(seed, epoch)`` (:meth:`AgentForecastDataset.set_epoch`), so the corruption of an
agent depends only on (seed, epoch, scenario, track), never on worker count or order. Sample agents keep
their current step (they are marked as predicted agents for the generators). A split is used as it is.

Parts are read lazily, one at a time, and kept in a small cache; :class:`PartGroupedSampler` visits the
samples part by part (shuffled in both levels, deterministic in ``(seed, epoch)``), so each DataLoader
worker builds each part at most once per epoch.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from rmpdata.arrays import IntArray
from rmpdata.dataset import Dataset, open_dataset
from rmpdata.errors import InputError
from rmpdata.masking.config import Pipeline
from rmpdata.masking.split import split_rederive
from rmpdata.train.config import DataConfig
from rmpdata.train.samples import (  # the numpy side of the samples
    AGENT_FEATURES,
    MAP_FEATURES,
    NUM_OBJECT_TYPES,
    NUM_POLYLINE_TYPES,
    RELATIVE_FEATURES,
    DatasetShape,
    PartSamples,
    _selected_tracks,
    agent_feature_size,
    build_part_samples,
    dataset_shape,
    epoch_seed,
    map_feature_size,
)

__all__ = [
    "AGENT_FEATURES",
    "MAP_FEATURES",
    "NUM_OBJECT_TYPES",
    "NUM_POLYLINE_TYPES",
    "RELATIVE_FEATURES",
    "AgentForecastDataset",
    "DatasetShape",
    "PartGroupedSampler",
    "PartSamples",
    "agent_feature_size",
    "build_part_samples",
    "collate",
    "dataset_shape",
    "epoch_seed",
    "map_feature_size",
    "sample_tensors",
]


class AgentForecastDataset(torch.utils.data.Dataset):
    """A torch Dataset of agent-centric samples over an rmpdata dataset or split (see the module docstring).

    Args:
        dataset: a dataset or split directory (or an opened :class:`rmpdata.dataset.Dataset`).
        config: sizes and the sample selection (``samples``: targets, scored or full_future).
        pipeline: on-the-fly corruption of a clean dataset; a split is used as it is and the pipeline is
            not applied to it (``uses_masking`` says which); ``None`` for none.
        seed: the masking seed (each epoch draws from ``(seed, epoch)``).
        training: samples need a valid future step (True) or only an observed state (False).
        cache_parts: parts kept built in memory (LRU).
    """

    def __init__(
        self,
        dataset: Dataset | str,
        config: DataConfig,
        *,
        pipeline: Pipeline | None = None,
        seed: int = 0,
        training: bool = True,
        cache_parts: int = 2,
    ) -> None:
        self.dataset = open_dataset(dataset)
        self.config = config
        self.shape = dataset_shape(self.dataset)
        self.pipeline = None if self.dataset.is_split else pipeline
        # what `rmpdata mask` would re-derive from the observed positions of this dataset
        self.rederive = split_rederive(self.dataset, self.pipeline) if self.pipeline is not None else None
        self.seed = int(seed)
        self.training = training
        self.cache_parts = max(1, int(cache_parts))
        self.epoch = 0
        self._cache: OrderedDict[tuple[str, int], PartSamples] = OrderedDict()
        self.parts = list(self.dataset.parts)
        counts = []
        for part in self.parts:
            tables = self.dataset.read_part(
                part,
                ["agents"],
                columns={
                    "agents": ["valid", "is_target", "is_scored", "track_id"]
                    + (["gt_valid", "gt_track_id"] if self.dataset.is_split else [])
                },
            )
            chosen = _selected_tracks(
                tables["agents"],
                self.shape.num_steps,
                self.shape.current_step,
                config.samples,
                training or self.pipeline is not None,
            )
            counts.append(int(chosen.sum()))
        self.part_counts = np.asarray(counts, dtype=np.int64)
        self.part_offsets = np.concatenate([[0], np.cumsum(self.part_counts)]).astype(np.int64)
        if self.part_offsets[-1] == 0:
            raise InputError(
                f"no samples: no agent is selected by data.samples = {config.samples!r}"
                + (" with a valid future" if training else ""),
                file=str(self.dataset.path),
            )

    @property
    def uses_masking(self) -> bool:
        """Whether samples are corrupted on the fly (a dataset with a masking pipeline, not a split)."""
        return self.pipeline is not None

    def set_epoch(self, epoch: int) -> None:
        """Draw the on-the-fly corruption of ``epoch`` (no effect without masking)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return int(self.part_offsets[-1])

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_cache"] = OrderedDict()  # workers build their own parts
        return state

    def part_samples(self, part_index: int) -> PartSamples:
        """The built samples of part ``part_index`` (for this epoch's corruption)."""
        key = (self.parts[part_index], self.epoch if self.uses_masking else 0)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        tables = self.dataset.read_part(
            key[0], [t for t in ("scenarios", "agents", "map") if self.dataset.has_table(t)]
        )
        built = build_part_samples(
            tables,
            self.config,
            self.shape,
            pipeline=self.pipeline,
            seed=epoch_seed(self.seed, self.epoch) if self.uses_masking else 0,
            training=self.training,
            where=f"{self.dataset.path}/{key[0]}",
            rederive=self.rederive,
        )
        if built.num_samples != self.part_counts[part_index]:  # the selection reads the truth only
            raise InputError(
                f"part built {built.num_samples} samples, expected {self.part_counts[part_index]}",
                file=f"{self.dataset.path}/{key[0]}",
            )
        self._cache[key] = built
        while len(self._cache) > self.cache_parts:
            self._cache.popitem(last=False)
        return built

    def locate(self, index: int) -> tuple[int, int]:
        """(part index, sample index within the part) of global sample ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(index)
        part = int(np.searchsorted(self.part_offsets, index, side="right") - 1)
        return part, int(index - self.part_offsets[part])

    def __getitem__(self, index: int) -> dict[str, Any]:
        part, local = self.locate(int(index))
        return sample_tensors(self.part_samples(part), local, self.shape.history_steps)


def sample_tensors(samples: PartSamples, i: int, history_steps: int) -> dict[str, Any]:
    """One sample of a built part as tensors (the features of the module table)."""
    a = samples.arrays
    n_a = int(a["num_agents"][i])
    n_l = int(a["num_segments"][i])
    numeric = a["agent_numeric"][i, :n_a]  # (n_a, T, len(AGENT_FEATURES))
    valid = a["agent_step_valid"][i, :n_a]
    type_onehot = np.eye(NUM_OBJECT_TYPES, dtype=np.float32)[a["agent_type"][i, :n_a]]
    steps = np.eye(history_steps, dtype=np.float32)
    agents = np.concatenate(
        [
            numeric,
            np.broadcast_to(type_onehot[:, None, :], (n_a, history_steps, NUM_OBJECT_TYPES)),
            np.broadcast_to(a["agent_size"][i, :n_a, None, :], (n_a, history_steps, 2)),
            valid[..., None].astype(np.float32),
            np.broadcast_to(steps[None], (n_a, history_steps, history_steps)),
        ],
        axis=-1,
    )
    agents = np.where(valid[..., None], agents, 0.0).astype(np.float32)
    map_type = np.eye(NUM_POLYLINE_TYPES, dtype=np.float32)[a["map_type"][i, :n_l]]
    point_valid = a["map_point_valid"][i, :n_l]
    points_per_segment = point_valid.shape[-1]
    map_features = np.concatenate(
        [
            a["map_points"][i, :n_l],
            np.broadcast_to(map_type[:, None, :], (n_l, points_per_segment, NUM_POLYLINE_TYPES)),
        ],
        axis=-1,
    )
    map_features = np.where(point_valid[..., None], map_features, 0.0).astype(np.float32)
    relative = a["relative"][i, :n_l]
    return {
        "agents": torch.from_numpy(agents),
        "agent_step_valid": torch.from_numpy(np.ascontiguousarray(valid)),
        "agent_position": torch.from_numpy(a["agent_position"][i, :n_a].copy()),
        "map": torch.from_numpy(map_features),
        "map_point_valid": torch.from_numpy(np.ascontiguousarray(point_valid)),
        "map_position": torch.from_numpy(a["map_position"][i, :n_l].copy()),
        "relative": torch.from_numpy(relative.copy()),
        "relative_valid": torch.from_numpy(relative[..., -1] > 0),
        "future": torch.from_numpy(a["future"][i].copy()),
        "future_valid": torch.from_numpy(a["future_valid"][i].copy()),
        "history": torch.from_numpy(a["history"][i, :n_a].copy()),
        "history_valid": torch.from_numpy(np.ascontiguousarray(a["history_valid"][i, :n_a])),
        "sample_valid": torch.tensor(bool(a["sample_valid"][i])),
        "origin": torch.from_numpy(a["origin"][i].astype(np.float64)),
        "rotation": torch.tensor(float(a["rotation"][i]), dtype=torch.float64),
        "scenario_id": str(samples.scenario_id[i]),
        "track_id": str(samples.track_id[i]),
    }


#: Keys padded along the agent axis (dim 0 of a sample) and the map axis.
_AGENT_KEYS = ("agents", "agent_step_valid", "agent_position", "history", "history_valid")
_MAP_KEYS = ("map", "map_point_valid", "map_position", "relative", "relative_valid")


def _pad(tensors: Sequence[torch.Tensor], length: int) -> torch.Tensor:
    first = tensors[0]
    out = torch.zeros((len(tensors), length, *first.shape[1:]), dtype=first.dtype)
    for b, t in enumerate(tensors):
        out[b, : t.shape[0]] = t
    return out


def collate(samples: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Stack samples into a batch, padding the agent and map axes (at least one map slot, all masked).

    Adds ``agent_mask`` (B, N_a) and ``map_mask`` (B, N_l) bool; ``scenario_id``/``track_id`` stay lists.
    """
    batch: dict[str, Any] = {}
    n_a = max(int(s["agents"].shape[0]) for s in samples)
    n_l = max(1, max(int(s["map"].shape[0]) for s in samples))
    for key in _AGENT_KEYS:
        batch[key] = _pad([s[key] for s in samples], n_a)
    for key in _MAP_KEYS:
        batch[key] = _pad([s[key] for s in samples], n_l)
    batch["agent_mask"] = _pad([torch.ones(s["agents"].shape[0], dtype=torch.bool) for s in samples], n_a)
    batch["map_mask"] = _pad([torch.ones(s["map"].shape[0], dtype=torch.bool) for s in samples], n_l)
    for key in ("future", "future_valid", "sample_valid", "origin", "rotation"):
        batch[key] = torch.stack([s[key] for s in samples])
    for key in ("scenario_id", "track_id"):
        batch[key] = [s[key] for s in samples]
    return batch


class PartGroupedSampler(torch.utils.data.Sampler[int]):
    """Sample indices part by part, shuffled by ``(seed, epoch)``.

    The part order and the order within each part are shuffled with a generator seeded by
    ``(seed, epoch)`` (``shuffle=False``: dataset order). Call :meth:`set_epoch`.
    """

    def __init__(self, dataset: AgentForecastDataset, *, shuffle: bool = True, seed: int = 0) -> None:
        self.offsets = dataset.part_offsets
        self.shuffle = shuffle
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Use the order of ``epoch`` from now on."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def indices(self) -> IntArray:
        """(S,) int64 sample indices of the current epoch, part by part."""
        parts = np.arange(self.offsets.size - 1)
        if not self.shuffle:
            return np.arange(int(self.offsets[-1]))
        rng = np.random.default_rng([self.seed, self.epoch])
        pieces = [
            self.offsets[p] + rng.permutation(int(self.offsets[p + 1] - self.offsets[p]))
            for p in rng.permutation(parts)
        ]
        return np.concatenate(pieces) if pieces else np.zeros(0, dtype=np.int64)

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices().tolist())
