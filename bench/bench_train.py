"""The trainer's costs: parameters, step time, training vs data-loading samples/s, peak memory.

Measured in one process, torch and numpy limited to ``--threads`` (default 1) so that figures compare on
the same cores:

- parameters of every named config (``tiny``, ``small``, ``paper``) with and without the recovery module,
  for the AV1 layout (20 history / 30 future steps) and the WOMD layout (11 / 80);
  goal (issue 12): the module adds at most 5% of the parameters (the paper measured +1.2% on MTR);
- step time (forward + backward + AdamW step) of ``tiny`` with and without recovery on the same fixed
  batches, the fastest step of rounds that alternate the two models (robust to a shared machine);
  goal: the module costs at most 5% of the step time (paper +1.1%);
- training samples/s of ``tiny`` (batch size of the config), and data-loading samples/s of the torch
  Dataset + collate over the same data (parts built from the Parquet files: clean, and with on-the-fly
  ``rmp70`` masking, which rebuilds every part each epoch), over every sample (a part is built once, as in
  an epoch); goal: loading >= 3x what ``tiny`` trains;
- peak resident memory of the process (``ru_maxrss``) after each phase;
- on a GPU (when torch sees one): the step time of ``small`` and ``paper`` on it.

Data: the real AV1 sequences converted with ``rmpdata convert av1`` when ``--av1 DIR`` (a dataset
directory) is given, else synthetic WOMD-sized scenes (``rmpdata.synthetic``). Every agent with a full
future is a sample (``full_future``). Run ``python bench/bench_train.py [--quick] [--av1 DATASET]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "POLARS_MAX_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from rmpdata.masking.config import load_preset  # noqa: E402
from rmpdata.synthetic import write_synthetic_dataset  # noqa: E402
from rmpdata.train.config import ModelConfig, named_config  # noqa: E402
from rmpdata.train.data import AgentForecastDataset, PartGroupedSampler, collate  # noqa: E402
from rmpdata.train.losses import total_loss  # noqa: E402
from rmpdata.train.model import RecoverThenPredict, count_parameters  # noqa: E402


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def with_recovery(config: ModelConfig, recovery: bool) -> ModelConfig:
    return ModelConfig(**{**config.__dict__, "recovery": recovery})


def parameter_table() -> None:
    print("parameters (with recovery / without / share of the module):")
    for name in ("tiny", "small", "paper"):
        for label, (t_p, t_f) in (("AV1 20/30", (20, 30)), ("WOMD 11/80", (11, 80))):
            config = named_config(name).model
            on = count_parameters(RecoverThenPredict(with_recovery(config, True), t_p, t_f))
            off = count_parameters(RecoverThenPredict(with_recovery(config, False), t_p, t_f))
            print(f"  {name:6s} {label:11s} {on:>10,} / {off:>10,}  +{100 * (on / off - 1):.2f}%")


def step_times(model: torch.nn.Module, batches: list[dict], device: str) -> list[float]:
    """Seconds of one training step (forward, backward, AdamW) on each of the fixed batches."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    moved = [{k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in b.items()} for b in batches]
    times = []
    for batch in moved:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        terms = total_loss(model(batch), batch)
        optimizer.zero_grad()
        terms.total.backward()
        optimizer.step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return times


def interleaved_step_seconds(models: dict, batches: list[dict], device: str, repeats: int) -> dict:
    """Per model, the fastest step over ``repeats`` rounds that alternate the models (one warm-up round).

    Alternating and taking the minimum keeps a noisy shared machine from favouring one model.
    """
    best = {name: float("inf") for name in models}
    for r in range(repeats + 1):
        for name, model in models.items():
            times = step_times(model, batches, device)
            if r:
                best[name] = min(best[name], min(times))
    return best


def loading_rate(data: AgentForecastDataset, batch_size: int, max_batches: int) -> tuple[float, int]:
    """Samples/s of DataLoader(num_workers=0) over fresh parts (cache cleared), and the samples read."""
    data._cache.clear()
    sampler = PartGroupedSampler(data, seed=0)
    loader = torch.utils.data.DataLoader(data, batch_size=batch_size, sampler=sampler, collate_fn=collate)
    start = time.perf_counter()
    count = 0
    for i, batch in enumerate(loader):
        count += len(batch["scenario_id"])
        if i + 1 >= max_batches:
            break
    return count / (time.perf_counter() - start), count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer batches and repeats")
    parser.add_argument(
        "--av1", help="an AV1 dataset directory (rmpdata convert av1 ...) instead of synthetic scenes"
    )
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} logical CPUs, torch {torch.__version__}, "
        f"{args.threads} torch thread(s); load average {os.getloadavg()[0]:.1f} at start"
    )
    parameter_table()

    tiny = named_config("tiny")
    data_config = tiny.data.__class__(**{**tiny.data.__dict__, "samples": "full_future"})
    with tempfile.TemporaryDirectory() as tmp:
        if args.av1:
            path = Path(args.av1)
            what = f"AV1 dataset {path}"
        else:
            path = Path(tmp) / "synthetic"
            write_synthetic_dataset(path, 16 if args.quick else 48, seed=0, scenes_per_part=8, progress=False)
            what = "synthetic WOMD-sized scenes"
        clean = AgentForecastDataset(path, data_config, cache_parts=1)
        masked = AgentForecastDataset(path, data_config, pipeline=load_preset("rmp70"), cache_parts=1)
        print(
            f"data: {what}, {len(clean):,} samples (every agent with a full future), "
            f"{clean.shape.history_steps} history / {clean.shape.future_steps} future steps"
        )
        batch_size = tiny.optim.batch_size
        max_batches = 10**9  # whole parts: the build of a part is paid once per part, as in training
        clean_rate, n_clean = loading_rate(clean, batch_size, max_batches)
        masked_rate, n_masked = loading_rate(masked, batch_size, max_batches)
        print(
            f"data loading (Dataset + collate, parts built from Parquet): clean {clean_rate:,.0f} samples/s "
            f"({n_clean} samples), on-the-fly rmp70 {masked_rate:,.0f} samples/s ({n_masked}); peak RSS {peak_mib():,.0f} MiB"
        )

        count = 2 if args.quick else 4
        batches = [
            collate([clean[(b * batch_size + i) % len(clean)] for i in range(batch_size)])
            for b in range(count)
        ]
        repeats = 2 if args.quick else 5
        models = {}
        for recovery in (True, False):
            torch.manual_seed(0)
            models[recovery] = RecoverThenPredict(
                with_recovery(tiny.model, recovery), clean.shape.history_steps, clean.shape.future_steps
            )
        seconds = interleaved_step_seconds(models, batches, "cpu", repeats)
        train_rate = batch_size / seconds[True]
        print(
            f"tiny step (batch {batch_size}, CPU): {1000 * seconds[True]:.0f} ms with recovery, "
            f"{1000 * seconds[False]:.0f} ms without: module +{100 * (seconds[True] / seconds[False] - 1):.1f}% (goal <= 5%)"
        )
        print(
            f"training samples/s (tiny): {train_rate:,.0f}; loading / training: clean {clean_rate / train_rate:.1f}x, "
            f"rmp70 {masked_rate / train_rate:.1f}x (goal >= 3x); peak RSS {peak_mib():,.0f} MiB"
        )

        if torch.cuda.is_available():
            for name in ("small", "paper"):
                config = named_config(name)
                data = AgentForecastDataset(
                    path, config.data.__class__(**{**config.data.__dict__, "samples": "full_future"})
                )
                gpu_batches = [collate([data[(b * 32 + i) % len(data)] for i in range(32)]) for b in range(4)]
                model = RecoverThenPredict(
                    config.model, data.shape.history_steps, data.shape.future_steps
                ).cuda()
                s = interleaved_step_seconds({name: model}, gpu_batches, "cuda", 3)[name]
                print(
                    f"GPU {torch.cuda.get_device_name()}: {name} step (batch 32) {1000 * s:.1f} ms, "
                    f"peak GPU memory {torch.cuda.max_memory_allocated() / 2**20:,.0f} MiB"
                )
        else:
            print("GPU: none visible to torch; the small/paper GPU step times were not measured")


if __name__ == "__main__":
    main()
