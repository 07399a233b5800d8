"""Run every benchmark and print one table.

    python -m bench.run            # full sizes (a few minutes on 2 cores)
    python -m bench.run --quick    # small sizes, a smoke test
    python -m bench.run --only engine,grnn --json

Each row: what was measured, the figure, the reference measured in the same run, the target,
and whether it was met. Benchmarks live in bench/bench_*.py and expose rows(quick) -> list[dict].
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time

SUITES = ("wavelet", "grnn", "engine", "handler", "service", "load")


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    parser.add_argument("--only", default=",".join(SUITES), help="comma-separated suites")
    parser.add_argument("--json", action="store_true", help="print JSON rows instead")
    args = parser.parse_args(argv)
    rows: list[dict] = []
    for name in args.only.split(","):
        name = name.strip()
        if name not in SUITES:
            parser.error(f"unknown suite {name!r}; suites are {', '.join(SUITES)}")
        started = time.perf_counter()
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
        print(f"[bench] {name} done in {time.perf_counter() - started:.1f} s", file=sys.stderr)
    if args.json:
        print(json.dumps({"machine": _machine(), "rows": rows}, indent=2, default=float))
    else:
        print(f"Machine: {_machine()}\n")
        print(format_rows(rows))
    return 0 if all(r.get("ok") is not False for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
