"""Does training the axes of one device in parallel pay? An interleaved measurement.

    python -m bench.parallel_axes [--rounds 4] [--hz 1]

The chamber day of `bench.bench_long` (one run, 86,400 samples at 1 Hz, three axes),
fitted and evaluated one axis at a time as the service does (`models.evaluation.
fit_and_evaluate` on a `DriftModel` of that axis), three ways, alternated round by round:
one after the other; on two threads; in a pool of two processes (forkserver, the models
imported by the server once, so a fork costs no imports; the pool's start is counted).
Prints each way's wall times and their medians. The service builds the axes on threads
(`models.parallel`; why not processes: docs/design-choices.md).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

from bench.bench_long import AXES, chamber_runs


def one_axis(job: tuple) -> str:
    """Fit and evaluate one axis of `runs`; returns the candidate it serves."""
    from models.drift import DriftModel
    from models.evaluation import fit_and_evaluate

    runs, axis = job
    model = DriftModel(axes=[axis])
    fit_and_evaluate(model, runs)
    return model.choice_[axis]


def timed(way: str, runs) -> tuple[float, list[str]]:
    jobs = [(runs, axis) for axis in AXES]
    started = time.perf_counter()
    if way == "one after the other":
        out = [one_axis(job) for job in jobs]
    elif way == "two threads":
        with ThreadPoolExecutor(2) as pool:
            out = list(pool.map(one_axis, jobs))
    else:
        context = mp.get_context("forkserver")
        context.set_forkserver_preload(["models.drift", "models.evaluation"])
        with ProcessPoolExecutor(2, mp_context=context) as pool:
            out = list(pool.map(one_axis, jobs))
    return time.perf_counter() - started, out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--hz", type=float, default=1.0, help="sample rate of the day")
    args = parser.parse_args(argv)
    runs = chamber_runs(1, args.hz, 86_400)
    ways = ("one after the other", "two threads", "two processes")
    seconds: dict[str, list[float]] = {way: [] for way in ways}
    choices = set()
    for _ in range(args.rounds):
        for way in ways:
            s, out = timed(way, runs)
            seconds[way].append(s)
            choices.add(tuple(out))
    if len(choices) != 1:
        raise RuntimeError(f"the ways chose differently: {choices}")
    print("| way | median (s) | runs (s) |\n|---|---|---|")
    for way in ways:
        runs_s = ", ".join(f"{s:.2f}" for s in seconds[way])
        print(f"| {way} | {statistics.median(seconds[way]):.2f} | {runs_s} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
