"""The robustness experiment on real Argoverse 1 data: does recover-then-predict degrade less?

Regenerates the figure of ``docs/robustness.md`` (the seed paper's Figures 7-8 at this project's scale):

1. unpacks the 2,534 training sequences of ``../shared/data/av1-train/`` into ``WORK/av1-train-csv`` and
   converts them (``rmpdata convert av1``); converts the 393 validation sequences of ``../shared/data/av1``;
2. trains the three ablation variants with the trainer's named configs (``rmpdata train --config``):
   (a) ``SIZE-a``: no recovery module, clean data; (b) ``SIZE-b``: no recovery, on-the-fly ``rmp70``
   masking (augmentation only); (c) ``SIZE-c``: the recovery module with ``rmp70``; every agent with a full
   future is a sample; each run gets the same seed and the same number of epochs (``--epochs``) or, without
   it, the same time budget (``--minutes``); ``--parallel`` trains the three at once;
3. builds a random-steps suite (0, 0.3, 0.5, 0.7, 0.9) and a truncation suite (20, 10, 5, 2, 1 kept
   steps) of the validation set (``rmpdata splits make``);
4. runs ``rmpdata robustness`` on both with the three runs and the CTRV baseline, and prints
   brier-minFDE and minADE at K = 6 per level, the relative degradation from 0% to 70% missing, and
   whether (c) degrades less than (a) and (b).

No checkpoint is picked on the validation set (its levels are the test here): every run is scored with
its last checkpoint. Every step resumes: re-running the script recomputes nothing that is there.

    python bench/robustness_av1.py --work /tmp/robustness-av1 --epochs 3 --parallel   # the recorded run (docs/robustness.md)
    python bench/robustness_av1.py --work /tmp/robustness-av1                 # 3 x 30 min of training on 2 cores
    python bench/robustness_av1.py --work /tmp/ra --minutes 2 --train-sequences 300   # a smoke run (~10 min)

The numbers are data, not committed: ``WORK/robustness/`` holds the table, curves and report, and
``WORK/experiment.json`` the figures printed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("RMPDATA_SHARED_DATA", ROOT.parent / "shared" / "data"))
TARBALL = SHARED / "av1-train" / "sequences-401-3000.tar.xz"
VALIDATION = SHARED / "av1"
RANDOM_STEPS = "0,0.3,0.5,0.7,0.9"
TRUNCATE = "20,10,5,2,1"
VARIANTS = {"a": "no recovery, clean data", "b": "no recovery, rmp70 masking", "c": "recovery, rmp70 masking"}
METRICS = ("brier-minFDE_6", "minADE_6")


def _rmpdata(*args: str) -> None:
    command = [sys.executable, "-m", "rmpdata.cli", *args]
    print("$ rmpdata " + " ".join(args), flush=True)
    subprocess.run(command, check=True)


def _unpack(work: Path, limit: int | None) -> Path:
    folder = work / "av1-train-csv"
    done = folder / ".unpacked"
    if not done.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        # One pass in archive order: seeking back in an xz stream decompresses it again from the start.
        with tarfile.open(TARBALL, mode="r|xz") as archive:
            for member in archive:
                if not (member.isfile() and member.name.endswith(".csv")):
                    continue
                member.name = Path(member.name).name  # flat, whatever folder the tarball used
                archive.extract(member, folder, filter="data")
        if limit:
            # the first N sequences by name, whatever order the archive holds them in
            for extra in sorted(folder.glob("*.csv"), key=lambda p: p.name)[limit:]:
                extra.unlink()
        done.write_text("ok\n")
    return folder


def _convert(inputs: Path, out: Path, workers: int) -> Path:
    if not (out / "manifest.json").is_file():
        _rmpdata("convert", "av1", str(inputs), "-o", str(out), "--workers", str(workers), "--quiet")
    return out


def _finished(run: Path) -> bool:
    return (run / "checkpoints" / "last.pt").is_file() and (run / ".finished").is_file()


def _train_command(train: Path, run: Path, config: str, args: argparse.Namespace) -> list[str]:
    command = ["train", str(train), "-o", str(run), "--config", config, "--samples", "full_future"]
    command += ["--seed", str(args.seed), "--max-minutes", str(args.minutes), "--quiet"]
    if args.epochs:
        command += ["--epochs", str(args.epochs)]
    threads = args.threads or (1 if args.parallel else None)
    if threads:
        command += ["--threads", str(threads)]
    if run.exists():
        command.append("--resume")
    return command


def _train_all(train: Path, work: Path, args: argparse.Namespace) -> dict[str, Path]:
    """Train the variants one after the other, or (``--parallel``) as one process each at the same time."""
    runs = {v: work / "runs" / v for v in VARIANTS}
    todo = {v: run for v, run in runs.items() if not _finished(run)}
    (work / "runs").mkdir(parents=True, exist_ok=True)
    commands = {v: _train_command(train, run, f"{args.size}-{v}", args) for v, run in todo.items()}
    if args.parallel:
        started = time.perf_counter()
        processes = {}
        for v, command in commands.items():
            print("$ rmpdata " + " ".join(command) + " &", flush=True)
            processes[v] = subprocess.Popen([sys.executable, "-m", "rmpdata.cli", *command])
        for v, process in processes.items():
            if process.wait() != 0:
                for other in processes.values():
                    other.terminate()  # the runs resume from their last epoch on the next call
                sys.exit(f"training variant {v} failed (exit {process.returncode})")
            seconds = time.perf_counter() - started
            (todo[v] / ".finished").write_text(f"{seconds:.1f} s ({len(todo)} runs in parallel)\n")
    else:
        for v, command in commands.items():
            started = time.perf_counter()
            _rmpdata(*command)
            (todo[v] / ".finished").write_text(f"{time.perf_counter() - started:.1f} s\n")
    return runs


def _suite(validation: Path, out: Path, family: str, levels: str, workers: int) -> Path:
    if not (out / "suite.json").is_file():
        _rmpdata("splits", "make", str(validation), "-o", str(out), "--family", family, "--levels", levels)
        # (workers: the 393 sequences are one part; a pool would only add start-up time)
    return out


def _figures(out: Path, models: list[str]) -> dict:
    import polars as pl

    table = pl.read_parquet(out / "tables" / "robustness.parquet")
    figures: dict = {"levels": {}, "degradation_0_to_0.7": {}, "first_10pct_loss_level": {}}
    for family in ("random_steps", "truncate"):
        rows = table.filter((pl.col("family") == family) & pl.col("metric").is_in(list(METRICS)))
        figures["levels"][family] = {
            f"{r['model']} {r['metric']} {r['level_name']}": r["value"] for r in rows.iter_rows(named=True)
        }
        figures["first_10pct_loss_level"][family] = {
            f"{r['model']} {r['metric']}": r["first_10pct_loss_level"]
            for r in rows.filter(pl.col("level_order") == 0).iter_rows(named=True)
        }
    at = table.filter(
        (pl.col("family") == "random_steps")
        & (pl.col("level") == 0.7)
        & pl.col("metric").is_in(list(METRICS))
    )
    for r in at.iter_rows(named=True):
        figures["degradation_0_to_0.7"][f"{r['model']} {r['metric']}"] = r["relative_degradation"]
    for metric in METRICS:
        d = {m: figures["degradation_0_to_0.7"].get(f"{m} {metric}") for m in models}
        if None not in (d.get("a"), d.get("b"), d.get("c")):
            figures[f"c_degrades_less_than_a_and_b ({metric})"] = bool(d["c"] < d["a"] and d["c"] < d["b"])
    return figures


def _print_table(out: Path, models: list[str]) -> None:
    import polars as pl

    table = pl.read_parquet(out / "tables" / "robustness.parquet")
    for family in ("random_steps", "truncate"):
        for metric in METRICS:
            rows = table.filter((pl.col("family") == family) & (pl.col("metric") == metric))
            levels = (
                rows.select("level_name", "level_order").unique().sort("level_order")["level_name"].to_list()
            )
            print(f"\n{family} {metric}")
            print(f"{'model':<8}" + "".join(f"{name:>18}" for name in levels))
            for model in models:
                line = rows.filter(pl.col("model") == model).sort("level_order")
                cells = [f"{v:.3f} (x{d:.2f})" for v, d in zip(line["value"], line["relative_degradation"])]
                print(f"{model:<8}" + "".join(f"{c:>18}" for c in cells))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--work", type=Path, required=True, help="scratch folder (kept; every step resumes)")
    parser.add_argument("--size", default="tiny", choices=("tiny", "small"), help="trainer config size")
    parser.add_argument("--minutes", type=float, default=30.0, help="training budget per variant (minutes)")
    parser.add_argument("--epochs", type=int, help="override the config's epochs")
    parser.add_argument("--threads", type=int, help="torch CPU threads while training")
    parser.add_argument(
        "--parallel",
        action="store_true",
        help="train the three variants at once, one process each (one torch thread each unless --threads)",
    )
    parser.add_argument(
        "--train-sequences", type=int, help="use only the first N training sequences (smoke runs)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = parser.parse_args()
    for path in (TARBALL, VALIDATION):
        if not path.exists():
            sys.exit(f"{path} not found (the shared sample data)")
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    train = _convert(_unpack(work, args.train_sequences), work / "train", args.workers)
    validation = _convert(VALIDATION, work / "validation", args.workers)
    runs = _train_all(train, work, args)
    suites = [
        _suite(validation, work / "suite-random_steps", "random_steps", RANDOM_STEPS, args.workers),
        _suite(validation, work / "suite-truncate", "truncate", TRUNCATE, args.workers),
    ]
    out = work / "robustness"
    command = ["robustness", *map(str, suites), "-o", str(out), "--baseline", "ctrv", "--checkpoint", "last"]
    command += ["--workers", str(args.workers), "--quiet"]
    for variant, run in runs.items():
        command += ["--model", f"{variant}={run}"]
    started = time.perf_counter()
    _rmpdata(*command)
    seconds = time.perf_counter() - started
    models = [*VARIANTS, "ctrv"]
    _print_table(out, models)
    figures = _figures(out, models)
    figures["robustness_seconds"] = seconds
    figures["training"] = {v: (work / "runs" / v / ".finished").read_text().strip() for v in VARIANTS}
    figures["config"] = {
        "size": args.size,
        "minutes": args.minutes,
        "epochs": args.epochs,
        "seed": args.seed,
        "parallel": args.parallel,
        "train_sequences": args.train_sequences or 2534,
    }
    (work / "experiment.json").write_text(json.dumps(figures, indent=2) + "\n")
    print(f"\nsuite evaluation (4 models x 10 levels x 393 sequences): {seconds:.1f} s")
    for key, value in figures.items():
        if key.startswith("c_degrades"):
            print(f"{key}: {value}")
    print(f"report: {out / 'report.html'}; figures: {work / 'experiment.json'}")


if __name__ == "__main__":
    main()
