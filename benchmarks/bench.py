"""Speed benchmark of hydrolift: one Case 1 run and batches of perturbed plants.

Run from the repository root::

    .venv/bin/python benchmarks/bench.py                       # batches of 1, 16, 256 runs
    .venv/bin/python benchmarks/bench.py --json out/bench.json # also write the result as JSON
    .venv/bin/python benchmarks/bench.py --batch-sizes 1 16 --repeats 3 --duration 10

Prints the table of :func:`hydrolift.bench.format_table` (with the machine's load average) and,
with ``--json``, writes the dict of :func:`hydrolift.bench.run_benchmark` as JSON.
``hydrolift bench [--json FILE]`` does the same. Measure on a quiet machine: the run
times are wall-clock.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=pathlib.Path, default=None, help="write the result to this JSON file")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 16, 256], help="runs per batch (default 1 16 256)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions (default 5)")
    parser.add_argument("--duration", type=float, default=40.0, help="simulated seconds per run (default 40)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant perturbations (default 0)")
    args = parser.parse_args(argv)

    import hydrolift  # noqa: F401  (sets the XLA options before JAX's backend starts)
    from hydrolift.batch import use_cpu_devices
    from hydrolift.bench import format_table, run_benchmark

    use_cpu_devices()  # one CPU device per core, if JAX's backend has not started yet
    result = run_benchmark(batch_sizes=tuple(args.batch_sizes), repeats=args.repeats, duration_s=args.duration, seed=args.seed)
    print(format_table(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
