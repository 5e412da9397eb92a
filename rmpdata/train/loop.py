"""The training loop: AdamW, the halving schedule, gradient clipping, validation, checkpoints, resume.

:func:`train` is what ``rmpdata train`` runs. It is deterministic on CPU for a given seed and thread
count: the model is initialised from ``seed``, the sampler shuffles from ``(seed, epoch)``, on-the-fly
masking draws from ``(seed, epoch)``, and the model has no dropout. A run killed at any point resumes
(``resume=True``) from its last completed epoch and reaches the same weights as an uninterrupted run.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from rmpdata.dataset import atomic_write_bytes, manifest_sha256, open_dataset
from rmpdata.errors import RmpdataError
from rmpdata.masking.config import Pipeline
from rmpdata.masking.split import resolve_pipeline
from rmpdata.storage import AnyPath
from rmpdata.train.checkpoints import (
    METRICS_FILE,
    RUN_FILE,
    CheckpointError,
    check_compatible,
    checkpoint_dir,
    load_checkpoint,
    read_run,
    save_checkpoint,
    write_run_file,
)
from rmpdata.train.config import DataConfig, TrainConfig
from rmpdata.train.data import AgentForecastDataset, PartGroupedSampler, collate, dataset_shape
from rmpdata.train.losses import total_loss
from rmpdata.train.model import RecoverThenPredict, count_parameters
from rmpdata.train.predict import predict_with_model

#: Validation metric per source: (evaluate metric name, the figure that picks the best checkpoint, lower is better).
VALIDATION: dict[str, tuple[str, str, bool]] = {
    "av1": ("av1", "brier-minFDE_6", True),
    "av2": ("av2", "brier-minFDE_6", True),
    "womd": ("waymo", "soft_map", False),
    "synthetic": ("waymo", "soft_map", False),
}


@dataclass
class TrainResult:
    """What a run reached: epochs completed, the last validation figures, where the files are."""

    run_dir: Path
    epochs: int
    global_step: int
    parameters: int
    last_validation: dict[str, float] = field(default_factory=dict)
    best_value: float | None = None
    seconds: float = 0.0
    stopped_early: bool = False


def lr_factor(epoch: int, halve_every: int, halve_from: int) -> float:
    """The schedule: 1 before epoch ``halve_from``, then halved every ``halve_every`` epochs (0-based)."""
    if epoch < halve_from:
        return 1.0
    return 0.5 ** ((epoch - halve_from) // halve_every + 1)


def resolve_mask_pipeline(preset: str) -> Pipeline | None:
    """``none`` -> None; a preset name or a pipeline file -> the pipeline."""
    if preset == "none":
        return None
    path = Path(preset)
    if path.suffix.lower() in (".toml", ".json") or path.exists():
        return resolve_pipeline(config=path)
    return resolve_pipeline(preset=preset)


def _flatten_scores(scores: dict[str, Any], metric: str) -> dict[str, float]:
    if metric.startswith("waymo"):
        values = scores.get("averages", {})
    else:
        values = {}
        for name, value in scores.get("values", {}).items():
            if isinstance(value, dict):  # per-K
                for k, v in value.items():
                    values[f"{name}_k{k}"] = v
            else:
                values[name] = value
    return {k: float(v) for k, v in values.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def validate_model(
    model: RecoverThenPredict,
    data: AgentForecastDataset,
    dataset_dir: AnyPath,
    *,
    device: str,
    batch_size: int,
    workers: int,
) -> dict[str, float]:
    """The source's official metrics of ``model`` on a validation dataset (targets)."""
    from rmpdata.metrics.evaluate import EvaluationOptions, evaluate

    metric = VALIDATION.get(data.shape.source, ("waymo", "soft_map", False))[0]
    table = predict_with_model(model, data, device=device, batch_size=batch_size, workers=workers)
    scores = evaluate(
        table,
        str(dataset_dir),
        metric,
        options=EvaluationOptions(progress=False, allow_missing_scenarios=True),
    )
    return _flatten_scores(scores, metric)


def _pick(values: dict[str, float], name: str) -> float | None:
    if name in values:
        return values[name]
    for key in sorted(values):  # Argoverse figures come per K: take K = 6 when present
        if key.startswith(name) and key.endswith("k6"):
            return values[key]
    return None


def _append_jsonl(path: Path, record: dict[str, Any]) -> None:
    with open(path, "a") as handle:
        handle.write(json.dumps(record, sort_keys=True) + "\n")


def _truncate_metrics(path: Path, epochs_done: int) -> None:
    """Keep only the lines of completed epochs (a resumed run rewrites what the killed one logged after)."""
    if not path.exists():
        return
    kept = [
        line
        for line in path.read_text().splitlines()
        if line and json.loads(line).get("epoch", 0) < epochs_done
    ]
    atomic_write_bytes(path, ("\n".join(kept) + ("\n" if kept else "")).encode())


def train(
    train_data: Path | str,
    run_dir: Path | str,
    config: TrainConfig,
    *,
    val_data: Path | str | None = None,
    device: str = "cpu",
    workers: int = 0,
    seed: int = 0,
    resume: bool = False,
    progress: bool | None = None,
    max_minutes: float | None = None,
    max_steps_per_epoch: int | None = None,
    amp: bool = False,
    threads: int | None = None,
) -> TrainResult:
    """Train a model on a dataset or split and write a run directory (see :mod:`rmpdata.train.checkpoints`).

    Args:
        train_data: a dataset (on-the-fly masking with ``config.optim.mask_preset``) or a split (used as is).
        run_dir: the output run directory; an existing one is refused unless ``resume``.
        config: the trainer config (:mod:`rmpdata.train.config`).
        val_data: validated after every epoch with the source's official metrics; picks ``best.pt``.
        device: ``cpu`` (default, tested) or ``cuda``.
        workers: DataLoader worker processes (the samples do not depend on it).
        seed: seeds the initial weights, the sample order and the on-the-fly masking.
        resume: continue from ``checkpoints/last.pt`` (the config must be the same).
        progress: a tqdm bar per epoch (``None``: only when stderr is a terminal).
        max_minutes: do not start an epoch that would end after this many minutes (estimated from the last).
        max_steps_per_epoch: cut every epoch after this many steps (tests, smoke runs).
        amp: bfloat16 autocast of the forward pass on CUDA (ignored on CPU).
        threads: torch CPU threads (``torch.set_num_threads``); None leaves torch's choice.
    """
    started = time.perf_counter()
    config.check()
    if threads is not None:
        torch.set_num_threads(int(threads))
    run_dir = Path(run_dir)
    train_ds = open_dataset(train_data)
    shape = dataset_shape(train_ds)
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise RmpdataError("--device cuda: no CUDA device is available to torch")
    val_ds = open_dataset(val_data) if val_data is not None else None
    if val_ds is not None:
        val_shape = dataset_shape(val_ds)
        if (val_shape.num_steps, val_shape.current_step) != (shape.num_steps, shape.current_step):
            raise RmpdataError(f"{val_ds.path}: validation data has another time layout than {train_ds.path}")
    pipeline = resolve_mask_pipeline(config.optim.mask_preset)
    if pipeline is not None and not train_ds.is_split:
        pipeline.check_history(shape.history_steps, source=config.optim.mask_preset)
    # The samples first: a dataset without samples is refused before anything is written.
    data = AgentForecastDataset(
        train_ds,
        config.data,
        pipeline=pipeline,
        seed=seed,
        training=True,
        cache_parts=len(train_ds.parts) if pipeline is None or train_ds.is_split else 2,
    )
    val = (
        AgentForecastDataset(
            val_ds,
            DataConfig(**{**config.data.__dict__, "samples": "targets"}),
            training=False,
            cache_parts=len(val_ds.parts),
        )
        if val_ds is not None
        else None
    )
    train_hash = manifest_sha256(train_ds.path)
    start_epoch, global_step, best_value = 0, 0, None
    last = checkpoint_dir(run_dir) / "last.pt"
    state = None
    if resume:
        saved_config, saved_shape, raw = read_run(run_dir)
        if saved_config.replace("optim", epochs=config.optim.epochs) != config:  # more epochs may be asked
            raise CheckpointError(
                f"{run_dir}: --resume with another config than the run's ({saved_config.name})"
            )
        if raw["train_manifest_sha256"] != train_hash:
            raise CheckpointError(f"{run_dir}: --resume on other training data than the run's")
        if last.exists():
            state = load_checkpoint(last)
            check_compatible(state, config, shape, str(last))
            start_epoch, global_step = int(state["epoch"]), int(state["global_step"])
            best_value = state.get("best_value")
        _truncate_metrics(run_dir / METRICS_FILE, start_epoch)
    else:
        if (run_dir / RUN_FILE).exists():
            raise RmpdataError(
                f"{run_dir}: already holds a run; pass --resume to continue it or choose another -o"
            )
        run_dir.mkdir(parents=True, exist_ok=True)
        write_run_file(run_dir, config, shape, train_hash, str(train_ds.path))

    optim = config.optim
    torch.manual_seed(seed)
    model = RecoverThenPredict(config.model, shape.history_steps, shape.future_steps).to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=optim.lr, weight_decay=optim.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda e: lr_factor(e, optim.lr_halve_every, optim.lr_halve_from)
    )
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])

    sampler = PartGroupedSampler(data, shuffle=True, seed=seed)
    loader = torch.utils.data.DataLoader(
        data,
        batch_size=optim.batch_size,
        sampler=sampler,
        collate_fn=collate,
        num_workers=workers,
        persistent_workers=False,
    )
    metrics_path = run_dir / METRICS_FILE
    parameters = count_parameters(model)
    result = TrainResult(run_dir, start_epoch, global_step, parameters, best_value=best_value)
    _, best_name, lower_better = VALIDATION.get(shape.source, ("waymo", "soft_map", False))
    epoch_seconds = None
    show = sys.stderr.isatty() if progress is None else progress
    for epoch in range(start_epoch, optim.epochs):
        if max_minutes is not None and epoch_seconds is not None:
            if time.perf_counter() - started + epoch_seconds > max_minutes * 60:
                result.stopped_early = True
                break
        epoch_start = time.perf_counter()
        data.set_epoch(epoch)
        sampler.set_epoch(epoch)
        model.train()
        sums: dict[str, float] = {}
        count = 0
        window_samples, window_start = 0, time.perf_counter()
        steps_total = len(loader) if max_steps_per_epoch is None else min(len(loader), max_steps_per_epoch)
        bar = tqdm(total=steps_total, desc=f"epoch {epoch + 1}/{optim.epochs}", disable=not show, leave=False)
        for step, batch in enumerate(loader):
            if max_steps_per_epoch is not None and step >= max_steps_per_epoch:
                break
            inputs = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp and device.startswith("cuda")):
                outputs = model(inputs)
            outputs = {k: v.float() for k, v in outputs.items()}
            terms = total_loss(
                outputs, inputs, kind=optim.prediction_loss, recovery_weight=optim.recovery_weight
            )
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), optim.grad_clip)
            optimizer.step()
            global_step += 1
            values = terms.as_floats()
            if not math.isfinite(values["loss"]):
                raise RmpdataError(
                    f"training diverged at epoch {epoch + 1}, step {step + 1}: loss {values['loss']}"
                )
            for k, v in values.items():
                sums[k] = sums.get(k, 0.0) + v
            count += 1
            window_samples += len(batch["scenario_id"])
            bar.update(1)
            if global_step % optim.log_every == 0:
                elapsed = time.perf_counter() - window_start
                _append_jsonl(
                    metrics_path,
                    {
                        "kind": "step",
                        "epoch": epoch,
                        "step": global_step,
                        "lr": optimizer.param_groups[0]["lr"],
                        "grad_norm": float(grad_norm),
                        "samples_per_s": window_samples / max(elapsed, 1e-9),
                        **values,
                    },
                )
                window_samples, window_start = 0, time.perf_counter()
        bar.close()
        lr = optimizer.param_groups[0]["lr"]
        scheduler.step()
        train_seconds = time.perf_counter() - epoch_start
        record: dict[str, Any] = {
            "kind": "epoch",
            "epoch": epoch,
            "step": global_step,
            "lr": lr,
            "train_seconds": train_seconds,
            "samples_per_s": count * optim.batch_size / max(train_seconds, 1e-9),
            **{f"train_{k}": v / max(count, 1) for k, v in sums.items()},
        }
        improved = False
        if val is not None and val_ds is not None:
            values = validate_model(
                model, val, val_ds.path, device=device, batch_size=optim.batch_size, workers=workers
            )
            record["val"] = values
            result.last_validation = values
            current = _pick(values, best_name)
            if current is not None and (
                best_value is None or (current < best_value if lower_better else current > best_value)
            ):
                best_value, improved = current, True
        state_out = {
            "config": json.dumps(config.to_dict(), sort_keys=True),
            "shape": json.dumps(
                {"source": shape.source, "num_steps": shape.num_steps, "current_step": shape.current_step}
            ),
            "train_manifest_sha256": train_hash,
            "epoch": epoch + 1,
            "global_step": global_step,
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "best_value": best_value,
        }
        folder = checkpoint_dir(run_dir)
        save_checkpoint(folder / f"epoch-{epoch + 1:04d}.pt", state_out)
        if improved:
            save_checkpoint(folder / "best.pt", state_out)
        save_checkpoint(folder / "last.pt", state_out)  # last: the resume point, written after the others
        record["seconds"] = time.perf_counter() - epoch_start
        _append_jsonl(metrics_path, record)
        epoch_seconds = record["seconds"]
        result.epochs, result.global_step, result.best_value = epoch + 1, global_step, best_value
    result.seconds = time.perf_counter() - started
    return result
