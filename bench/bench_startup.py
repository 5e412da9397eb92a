"""Benchmark: how long the ``rmpdata`` command takes to start, against a bare Python interpreter.

Measured, in one run, as the best of ``--repeats`` fresh processes each:

1. ``python -c pass``: the interpreter alone (the floor no command can beat);
2. ``rmpdata --version`` and ``rmpdata --help``: the goal is ``--help`` under 0.3 s;
3. ``rmpdata info --help`` and ``rmpdata convert --help``: a command's own parser (it imports that command's
   module only);
4. ``import rmpdata.cli`` with every command module imported, i.e. what each command paid before the
   parser became lazy (the named baseline), reported beside the lazy ``--help`` as a ratio.

Usage: ``python bench/bench_startup.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import time

EAGER = (
    "import importlib; c = importlib.import_module('rmpdata.cli.main'); "
    "[importlib.import_module(m.partition(':')[0]) for m, _ in c.COMMANDS.values()]; c.build_parser('convert')"
)


def best_of(argv: list[str], repeats: int) -> float:
    """The fastest wall time of ``repeats`` runs of ``argv`` (s); each must exit 0."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="fresh processes per measurement (best kept)")
    args = parser.parse_args()
    python = sys.executable
    command = [python, "-m", "rmpdata.cli"]
    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    rows = [
        ("python -c pass", [python, "-c", "pass"]),
        ("rmpdata --version", [*command, "--version"]),
        ("rmpdata --help", [*command, "--help"]),
        ("rmpdata info --help", [*command, "info", "--help"]),
        ("rmpdata convert --help", [*command, "convert", "--help"]),
        ("every command module imported (before)", [python, "-c", EAGER]),
    ]
    times = {name: best_of(argv, args.repeats) for name, argv in rows}
    for name, seconds in times.items():
        print(f"{name:<42} {seconds * 1e3:7.0f} ms")
    help_s = times["rmpdata --help"]
    print(
        f"rmpdata --help: {help_s:.3f} s (goal < 0.3 s: {'met' if help_s < 0.3 else 'NOT met'}); "
        f"{times['every command module imported (before)'] / help_s:.1f}x faster than importing every command "
        f"module; {help_s - times['python -c pass']:.3f} s above the bare interpreter"
    )


if __name__ == "__main__":
    main()
