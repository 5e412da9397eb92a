"""Checkpoints and run directories: atomic writes, ``torch.load(weights_only=True)``, compatibility checks.

A run directory (``rmpdata train ... -o RUN``)::

    RUN/
      run.json             the config, the dataset's time layout and source, the training data's manifest hash
      metrics.jsonl        one line per step interval and per epoch (losses, lr, samples/s, validation metrics)
      checkpoints/last.pt  after every epoch (resume point); epoch-0001.pt, ...; best.pt (best validation)

A checkpoint is a plain dict of tensors, numbers and strings (no pickled objects): ``format``,
``rmpdata_version``, ``config`` (JSON), ``shape`` (JSON), ``train_manifest_sha256``, ``epoch`` (completed
epochs), ``global_step``, ``model``, ``optimizer``, ``scheduler``, ``best_value``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import torch

from rmpdata.dataset import atomic_write_bytes, atomic_write_json
from rmpdata.errors import RmpdataError
from rmpdata.train.config import TrainConfig, from_dict
from rmpdata.train.data import DatasetShape

CHECKPOINT_FORMAT = "rmpdata.train.checkpoint/1"
RUN_FILE = "run.json"
METRICS_FILE = "metrics.jsonl"


class CheckpointError(RmpdataError):
    """A checkpoint or run directory that cannot be used (missing, another config, another version)."""


def _version() -> str:
    from rmpdata.version import __version__

    return __version__


def checkpoint_dir(run_dir: Path) -> Path:
    """The folder of a run's checkpoints (``RUN/checkpoints``)."""
    return Path(run_dir) / "checkpoints"


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (plus format and version) atomically with ``torch.save``."""
    buffer = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, "rmpdata_version": _version(), **state}, buffer)
    atomic_write_bytes(Path(path), buffer.getvalue())


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; a CheckpointError for anything else."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a foreign or truncated file
        raise CheckpointError(
            f"{path}: not a readable rmpdata checkpoint ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path}: not an rmpdata checkpoint (format {state.get('format') if isinstance(state, dict) else None!r})"
        )
    major = str(state.get("rmpdata_version", "")).split(".")[:2]
    if major != _version().split(".")[:2]:
        raise CheckpointError(
            f"{path}: written by rmpdata {state.get('rmpdata_version')}, incompatible with {_version()}"
        )
    return state


def write_run_file(
    run_dir: Path, config: TrainConfig, shape: DatasetShape, manifest_sha256: str, train_path: str
) -> None:
    """Write the run file (atomically): format, version, config, time layout and training data.

    Args:
        run_dir: the run directory.
        config: the trainer config.
        shape: the training data's time layout (a model is built for it).
        manifest_sha256: the hash of the training data's manifest.
        train_path: where the training data was read from.
    """
    atomic_write_json(
        Path(run_dir) / RUN_FILE,
        {
            "format": "rmpdata.train.run/1",
            "rmpdata_version": _version(),
            "config": config.to_dict(),
            "shape": {
                "source": shape.source,
                "num_steps": shape.num_steps,
                "current_step": shape.current_step,
            },
            "train_manifest_sha256": manifest_sha256,
            "train_data": train_path,
        },
    )


def read_run(run_dir: Path | str) -> tuple[TrainConfig, DatasetShape, dict[str, Any]]:
    """(config, time layout, raw run.json) of a run directory."""
    path = Path(run_dir) / RUN_FILE
    if not path.is_file():
        raise CheckpointError(f"{run_dir}: not a training run directory (no {RUN_FILE})")
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: cannot read: {exc}") from None
    config = from_dict(raw["config"], source=str(path))
    shape = DatasetShape(**raw["shape"])
    return config, shape, raw


def resolve_checkpoint(run_dir: Path | str, checkpoint: str = "best") -> Path:
    """``best`` / ``last`` of a run (best falls back to last when no validation ran), or a path."""
    folder = checkpoint_dir(Path(run_dir))
    if checkpoint in ("best", "last"):
        path = folder / f"{checkpoint}.pt"
        if checkpoint == "best" and not path.exists():
            path = folder / "last.pt"
        if not path.exists():
            raise CheckpointError(f"{run_dir}: no {checkpoint} checkpoint (has the run finished an epoch?)")
        return path
    return Path(checkpoint)


def check_compatible(state: dict[str, Any], config: TrainConfig, shape: DatasetShape, where: str) -> None:
    """A CheckpointError when the checkpoint was made with another model config or time layout."""
    saved = from_dict(json.loads(state["config"]), source=where)
    if saved.model != config.model or saved.data != config.data:
        raise CheckpointError(
            f"{where}: checkpoint was trained with another config ({saved.name}, not {config.name})"
        )
    saved_shape = DatasetShape(**json.loads(state["shape"]))
    if (saved_shape.num_steps, saved_shape.current_step) != (shape.num_steps, shape.current_step):
        raise CheckpointError(f"{where}: checkpoint is for {saved_shape}, not {shape}")
