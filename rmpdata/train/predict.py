"""Predictions of a trained run on a dataset or split: the predictions table ``rmpdata eval`` reads.

World coordinates, K modes (6 by default) with probabilities (softmax of the scores, summing to 1), every
future step of the source (AV1 30, AV2 60, WOMD 80 at 10 Hz: ``rmpdata eval`` subsamples to 2 Hz).
Agents never observed at or before the current step get no prediction, as with the baseline.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from rmpdata.arrays import FloatArray
from rmpdata.dataset import open_dataset
from rmpdata.errors import InputError
from rmpdata.metrics.predictions import predictions_table, write_predictions
from rmpdata.train.checkpoints import check_compatible, load_checkpoint, read_run, resolve_checkpoint
from rmpdata.train.config import DataConfig
from rmpdata.train.data import AgentForecastDataset, PartGroupedSampler, collate, dataset_shape
from rmpdata.train.model import RecoverThenPredict


def to_world(local: FloatArray, origin: FloatArray, rotation: FloatArray) -> FloatArray:
    """(A, ..., 2) float64 agent-frame points [m] -> world frame [m], given (A, 2) origins [m] and (A,) headings [rad]."""
    c = np.cos(rotation).reshape((-1,) + (1,) * (local.ndim - 2))
    s = np.sin(rotation).reshape(c.shape)
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    o = origin.reshape((origin.shape[0],) + (1,) * (local.ndim - 2) + (2,))
    return np.stack([x, y], axis=-1) + o


@torch.no_grad()
def predict_with_model(
    model: RecoverThenPredict,
    dataset: AgentForecastDataset,
    *,
    device: str = "cpu",
    batch_size: int = 64,
    workers: int = 0,
) -> pa.Table:
    """Run ``model`` over every sample of ``dataset`` (in dataset order) -> predictions table."""
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=PartGroupedSampler(dataset, shuffle=False),
        collate_fn=collate,
        num_workers=workers,
    )
    model.eval()
    scenario_ids: list[str] = []
    track_ids: list[str] = []
    xy_parts, prob_parts = [], []
    for batch in loader:
        sample_valid = batch["sample_valid"].numpy()
        inputs = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        out = model(inputs)
        local = out["trajectory"].float().cpu().numpy().astype(np.float64)
        prob = torch.softmax(out["logits"].float(), dim=-1).cpu().numpy().astype(np.float64)
        world = to_world(local, batch["origin"].numpy(), batch["rotation"].numpy())
        keep = np.flatnonzero(sample_valid)
        scenario_ids += [batch["scenario_id"][i] for i in keep]
        track_ids += [batch["track_id"][i] for i in keep]
        xy_parts.append(world[keep])
        prob_parts.append(prob[keep] / prob[keep].sum(axis=1, keepdims=True))
    k, t = model.config.num_modes, model.future_steps
    xy = np.concatenate(xy_parts) if xy_parts else np.zeros((0, k, t, 2))
    prob = np.concatenate(prob_parts) if prob_parts else np.zeros((0, k))
    return predictions_table(scenario_ids, track_ids, xy, prob)


def load_model(
    run_dir: Path | str, checkpoint: str = "best", device: str = "cpu"
) -> tuple[RecoverThenPredict, dict]:
    """The run's model with a checkpoint's weights (``best``, ``last`` or a path), in eval mode."""
    config, shape, raw = read_run(run_dir)
    path = resolve_checkpoint(run_dir, checkpoint)
    state = load_checkpoint(path)
    check_compatible(state, config, shape, str(path))
    model = RecoverThenPredict(config.model, shape.history_steps, shape.future_steps)
    model.load_state_dict(state["model"])
    return model.to(device).eval(), {"config": config, "shape": shape, "run": raw, "checkpoint": str(path)}


def predict_dataset(
    run_dir: Path | str,
    dataset_dir: Path | str,
    *,
    checkpoint: str = "best",
    device: str = "cpu",
    batch_size: int = 64,
    workers: int = 0,
    agents: str = "targets",
) -> pa.Table:
    """Predictions of a trained run for every selected agent of a dataset or split.

    Args:
        run_dir: a directory written by ``rmpdata train``.
        dataset_dir: a dataset or split of the same source and time layout as the training data.
        checkpoint: ``best``, ``last`` or a checkpoint path.
        device: ``cpu`` or ``cuda``.
        batch_size: samples per forward pass.
        workers: DataLoader worker processes (the predictions do not depend on it).
        agents: ``targets`` (``is_target``) or ``scored`` (``is_scored``: AV2 multi-agent).

    Raises:
        InputError / CheckpointError before any work when the dataset or checkpoint does not fit.
    """
    if agents not in ("targets", "scored"):
        raise ValueError(f"agents must be targets or scored, got {agents!r}")
    dataset = open_dataset(dataset_dir)
    model, info = load_model(run_dir, checkpoint, device)
    trained = info["shape"]
    shape = dataset_shape(dataset)
    if shape.source != trained.source and {shape.source, trained.source} != {"womd", "synthetic"}:
        raise InputError(
            f"the run was trained on {trained.source} data; this dataset is {shape.source}",
            file=str(dataset.path),
        )
    if (shape.num_steps, shape.current_step) != (trained.num_steps, trained.current_step):
        raise InputError(
            f"the run was trained on {trained.num_steps} steps / current {trained.current_step}; "
            f"this dataset has {shape.num_steps} / {shape.current_step}",
            file=str(dataset.path),
        )
    config: DataConfig = info["config"].data
    data = AgentForecastDataset(
        dataset, DataConfig(**{**config.__dict__, "samples": agents}), training=False, cache_parts=1
    )
    return predict_with_model(model, data, device=device, batch_size=batch_size, workers=workers)


def write_predictions_atomic(table: pa.Table, path: Path | str) -> None:
    """Write a predictions table to Parquet atomically (temporary name, fsync, rename)."""
    write_predictions(table, path)
