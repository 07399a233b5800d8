"""Run every benchmark and print one table (and, with --docs, write it into the docs).

    python -m bench.run                # full sizes (tens of minutes on 2 cores)
    python -m bench.run --quick        # small sizes, a smoke test
    python -m bench.run --only engine,grnn --json
    python -m bench.run --docs docs    # what `make bench` runs: also writes docs/benchmarks.md
    python -m bench.run --only load --docs docs   # re-measure one suite, keep the others
    python -m bench.ab REV --only handler         # this tree against a revision, interleaved

Each row: what was measured, the figure, the reference measured in the same run, the target,
and whether it was met. Benchmarks live in bench/bench_*.py and expose rows(quick) ->
list[dict]; a suite may also expose pages() -> {file name: Markdown} (from its last rows()),
written beside benchmarks.md.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

SUITES = (
    "wavelet",
    "grnn",
    "engine",
    "handler",
    "service",
    "training",
    "long",
    "selection",
    "load",
    "servers",
    "fleet",
    "push",
    "upload",
    "compensate",
)


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def format_rows(rows: list[dict]) -> str:
    """A Markdown table of benchmark rows."""
    lines = [
        "| benchmark | measured | target | reference (same run) | met |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        value = r["measured"]
        shown = f"{value:.4g} {r['unit']}" if isinstance(value, int | float) else str(value)
        met = "yes" if r.get("ok") else ("—" if r.get("ok") is None else "**no**")
        lines.append(f"| {r['benchmark']} | {shown} | {r['target']} | {r['reference']} | {met} |")
    return "\n".join(lines)


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"], capture_output=True, text=True, check=True
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def merge_runs(previous: dict, runs: dict) -> dict:
    """Suites measured now replace the same suites of an earlier run; the rest are kept."""
    merged = {**previous.get("suites", {}), **runs}
    return {"suites": {name: merged[name] for name in SUITES if name in merged}}


def write_docs(directory: Path, runs: dict, pages: dict[str, str]) -> None:
    """docs/benchmarks.md (each suite's machine, date and commit, then the table), its JSON
    twin (so `--only` re-measures some suites and keeps the others) and the suites' pages."""
    directory.mkdir(parents=True, exist_ok=True)
    store = directory / "benchmarks.json"
    previous = json.loads(store.read_text()) if store.exists() else {}
    merged = merge_runs(previous, runs)
    store.write_text(json.dumps(merged, indent=1, default=float) + "\n")
    suites = merged["suites"]
    provenance = ["| suite | measured | commit | took |", "|---|---|---|---|"] + [
        f"| {name} | {run['when']} | `{run['commit']}` | {run['seconds']:.0f} s |"
        for name, run in suites.items()
    ]
    rows = [row for run in suites.values() for row in run["rows"]]
    head = (
        f"Measured by `make bench` on {_machine()}. Every figure sits beside a reference "
        "measured in the same run of its suite; compare rows within one suite's run, not "
        "across runs (this machine's speed drifts). How each suite measures: the docstrings "
        "of `bench/*.py`. A change is compared with `python -m bench.ab REV --only SUITES`: "
        "the two trees' runs alternate in one sitting, and the medians' ratio is printed.\n"
    )
    body = f"# Benchmarks\n\n{head}\n{format_rows(rows)}\n\n" + "\n".join(provenance) + "\n"
    (directory / "benchmarks.md").write_text("<!-- written by make bench -->\n" + body)
    for name, text in pages.items():
        (directory / name).write_text(f"<!-- written by make bench -->\n{head}\n{text}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    parser.add_argument("--only", default=",".join(SUITES), help="comma-separated suites")
    parser.add_argument("--json", action="store_true", help="print JSON rows instead")
    parser.add_argument("--docs", type=Path, help="also write the tables into this directory")
    args = parser.parse_args(argv)
    if args.docs is not None and args.quick:
        parser.error("--docs records full-size runs only; drop --quick")
    rows: list[dict] = []
    runs: dict[str, dict] = {}
    pages: dict[str, str] = {}
    for name in args.only.split(","):
        name = name.strip()
        if name not in SUITES:
            parser.error(f"unknown suite {name!r}; suites are {', '.join(SUITES)}")
        when = f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC"
        clock = time.perf_counter()
        print(f"[bench] {name} …", file=sys.stderr, flush=True)
        try:
            module = importlib.import_module(f"bench.bench_{name}")
        except ModuleNotFoundError as exc:
            print(f"[bench] {name}: not available ({exc})", file=sys.stderr)
            continue
        suite_rows = module.rows(quick=args.quick)
        for row in suite_rows:
            row.setdefault("suite", name)
        rows.extend(suite_rows)
        if hasattr(module, "pages"):
            pages.update(module.pages())
        seconds = time.perf_counter() - clock
        runs[name] = {"when": when, "commit": _commit(), "seconds": seconds, "rows": suite_rows}
        print(f"[bench] {name} done in {seconds:.1f} s", file=sys.stderr)
    if args.docs is not None:
        write_docs(args.docs, runs, pages)
    if args.json:
        print(json.dumps({"machine": _machine(), "rows": rows}, indent=2, default=float))
    else:
        print(f"Machine: {_machine()}\n")
        print(format_rows(rows))
    return 0 if all(r.get("ok") is not False for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
