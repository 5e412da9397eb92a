"""Fault suite: SIGKILL every stage at random moments, re-run it, and check the output.

For each stage (``convert womd``, ``mask``, ``relative``, ``stats``) and worker count (1 and 2; ``stats``
has no workers), a run is killed with SIGKILL (the whole process group, workers too) at a moment drawn
uniformly from 5%..95% of that stage's uninterrupted wall time at that worker count, then the same command is re-run to the
end. Every re-run must exit 0 and leave files byte-identical to an uninterrupted run, with no temporary
file (``.*.tmp-<pid>``) and no lock file left anywhere. Also checked: a second writer started while the
first holds the output is refused (exit 1, "another rmpdata process (pid N) is writing here") and the
first completes with the reference files.

The reference of a stage is one uninterrupted run with 1 worker: the killed runs with 2 workers must
give the same files too (the output does not depend on the worker count).

Prints one line per stage and the totals; exits non-zero on any failure.
Usage: python bench/fault_suite.py [--kills 3] [--scenes 6] [--seed 0]
       [--plan convert:1,2 mask:1,2 relative:1,2 stats:1]
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

RMPDATA = [sys.executable, "-c", "import sys; from rmpdata.cli import main; sys.exit(main(sys.argv[1:]))"]


@dataclass
class Tally:
    """What the kills of one stage found."""

    kills: int = 0
    mid_run: int = 0  # the process was still running when the kill landed
    reruns_ok: int = 0
    identical: int = 0
    leftovers: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RMPDATA, *args], cwd=cwd, capture_output=True, text=True, check=False)


def files_of(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (relative path -> bytes)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def leftovers(root: Path) -> list[str]:
    """Temporary and lock files anywhere under ``root``."""
    return sorted(
        str(p.relative_to(root)) for p in root.rglob("*") if ".tmp-" in p.name or p.name == ".rmpdata.lock"
    )


@dataclass(frozen=True)
class Stage:
    """A command, the folder it writes, and how to prepare a fresh work folder for it."""

    name: str
    args: list[str]  # with {work} placeholders
    product: str  # the folder (relative to work) whose files are compared
    prepare: list[tuple[str, str]]  # (source in base, destination in work) copies


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=3, help="kills per stage and worker count")
    parser.add_argument("--scenes", type=int, default=6, help="synthetic WOMD scenes (2 per input file)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument(
        "--plan",
        nargs="+",
        default=["convert:1,2", "mask:1,2", "relative:1,2", "stats:1"],
        help="stage:worker counts to kill (stats has no workers)",
    )
    args = parser.parse_args(argv)
    plan = {item.split(":")[0]: [int(w) for w in item.split(":")[1].split(",")] for item in args.plan}
    rng = random.Random(args.seed)
    started = time.perf_counter()
    base = Path(tempfile.mkdtemp(prefix="rmpdata-faults-"))
    ok = True
    try:
        from rmpdata.demo import write_womd_files

        write_womd_files(base / "womd", num_scenes=args.scenes, seed=3, scenes_per_file=2)
        # The input of the later stages, made once.
        result = run(["convert", "womd", "womd", "-o", "plain", "--quiet"], base)
        if result.returncode != 0:
            raise SystemExit(f"setup failed: {result.stderr}")
        stages = [
            Stage("convert", ["convert", "womd", "womd", "-o", "out", "--quiet"], "out", [("womd", "womd")]),
            Stage(
                "mask",
                ["mask", "plain", "-o", "out", "--preset", "rmp70", "--quiet"],
                "out",
                [("plain", "plain")],
            ),
            Stage("relative", ["relative", "out", "--quiet"], "out", [("plain", "out")]),
            Stage(
                "stats", ["stats", "plain", "-o", "out", "--quiet", "--no-plots"], "out", [("plain", "plain")]
            ),
        ]
        print(
            f"fault suite: {args.scenes} synthetic WOMD scenes, {args.kills} kill(s) per stage and worker count"
        )
        totals = Tally()
        for stage in stages:
            if stage.name not in plan:
                continue
            reference, seconds = _reference(base, stage, stage.args)
            for workers in plan[stage.name]:
                tally = Tally()
                command = [*stage.args, *(["--workers", str(workers)] if stage.name != "stats" else [])]
                if command != stage.args:  # kill moments span this worker count's own run time
                    same, seconds = _reference(base, stage, command)
                    if same != reference:
                        tally.failures.append(f"{workers} workers give other files than 1 worker")
                for _ in range(args.kills):
                    delay = rng.uniform(0.05, 0.95) * seconds
                    _kill_and_rerun(base, stage, command, delay, reference, tally)
                line = (
                    f"  {stage.name:<9} workers {workers}: {tally.kills} kills ({tally.mid_run} mid-run, "
                    f"run {seconds:.1f} s), re-runs exit 0: {tally.reruns_ok}, identical: {tally.identical}, "
                    f"leftovers: {len(tally.leftovers)}"
                )
                print(line)
                for failure in tally.failures:
                    print(f"    FAILED: {failure}")
                ok &= not tally.failures and not tally.leftovers and tally.identical == tally.kills
                for key in ("kills", "mid_run", "reruns_ok", "identical"):
                    setattr(totals, key, getattr(totals, key) + getattr(tally, key))
                totals.leftovers += tally.leftovers
        concurrent = _two_writers(base)
        print(f"  two writers: {concurrent}")
        ok &= concurrent.startswith("second refused") and concurrent.endswith("identical: True")
        print(
            f"total: {totals.kills} kills ({totals.mid_run} mid-run), {totals.reruns_ok} re-runs exit 0, "
            f"{totals.identical} byte-identical, {len(totals.leftovers)} leftover files; "
            f"{time.perf_counter() - started:.1f} s"
        )
    finally:
        shutil.rmtree(base, ignore_errors=True)
    print("fault suite: OK" if ok else "fault suite: FAILED")
    return 0 if ok else 1


def _fresh(base: Path, stage: Stage, name: str) -> Path:
    work = base / name
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    for source, destination in stage.prepare:
        shutil.copytree(base / source, work / destination)
    return work


def _reference(base: Path, stage: Stage, command: list[str]) -> tuple[dict[str, bytes], float]:
    """The files and wall time of one uninterrupted run."""
    work = _fresh(base, stage, "reference")
    begun = time.perf_counter()
    result = run(command, work)
    seconds = time.perf_counter() - begun
    if result.returncode != 0:
        raise SystemExit(f"{stage.name}: the uninterrupted run failed: {result.stderr}")
    return files_of(work / stage.product), seconds


def _kill_and_rerun(
    base: Path, stage: Stage, command: list[str], delay: float, reference: dict[str, bytes], tally: Tally
) -> None:
    work = _fresh(base, stage, "work")
    process = subprocess.Popen(
        [*RMPDATA, *command],
        cwd=work,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the kill reaches the workers too
    )
    time.sleep(delay)
    tally.kills += 1
    if process.poll() is None:
        tally.mid_run += 1
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()
    _wait_for_group(process.pid)
    result = run(command, work)
    if result.returncode != 0:
        tally.failures.append(
            f"re-run after a kill at {delay:.2f} s exited {result.returncode}: {result.stderr[-300:]}"
        )
        return
    tally.reruns_ok += 1
    got = files_of(work / stage.product)
    if got == reference:
        tally.identical += 1
    else:
        differ = sorted(k for k in set(got) | set(reference) if got.get(k) != reference.get(k))
        tally.failures.append(f"kill at {delay:.2f} s: files differ: {', '.join(differ[:5])}")
    tally.leftovers += leftovers(work)


def _wait_for_group(pgid: int, timeout: float = 10.0) -> None:
    """Wait until no process of the killed group is left (workers die with it)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)


#: The second writer: imported before it starts (so it tries while the first one writes), it waits for
#: the first one's lock file to name a pid and then runs the same command.
SECOND_WRITER = """
import sys, time
from pathlib import Path
from rmpdata.cli import build_parser, main
import rmpdata.converters.womd, rmpdata.engine.stage  # noqa: E401,F401  (imported before the race starts)
build_parser()
lock = Path(sys.argv[1])
Path(sys.argv[2]).touch()  # ready: the parent starts the first writer now
deadline = time.monotonic() + 60
while time.monotonic() < deadline and not (lock.is_file() and lock.read_text().strip()):
    time.sleep(0.002)
sys.exit(main(sys.argv[3:]))
"""


def _two_writers(base: Path) -> str:
    """Start a convert, start a second into the same output while the first holds it; describe what happened."""
    stage = Stage("convert", [], "out", [("womd", "womd")])
    work = _fresh(base, stage, "two")
    reference = files_of(base / "plain")
    command = ["convert", "womd", "womd", "-o", "out", "--quiet"]
    second = subprocess.Popen(
        [
            sys.executable,
            "-c",
            SECOND_WRITER,
            str(work / "out" / ".rmpdata.lock"),
            str(work / "ready"),
            *command,
        ],
        cwd=work,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not (work / "ready").exists() and second.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    # Two workers: the first holds the lock while its pool starts, a window of seconds.
    first = run([*command, "--workers", "2"], work)
    _, second_err = second.communicate()
    if first.returncode != 0:
        return f"the first writer failed: {first.stderr[-300:]}"
    if second.returncode == 0:
        return "second NOT refused (it ran to the end)"
    if "another rmpdata process (pid" not in second_err:
        return f"second failed for another reason: {second_err[-300:]}"
    same = files_of(work / "out") == reference
    return (
        f"second refused ({second_err.strip().splitlines()[-1][:90]}...), first completed, identical: {same}"
    )


if __name__ == "__main__":
    sys.exit(main())
