"""Interleaved A/B of benchmark suites: another revision against this tree, in one sitting.

    python -m bench.ab REV [--only handler] [--rounds 5] [--quick]

REV is checked out in a temporary git worktree. Each round runs `python -m bench.run
--only SUITES --json` in both trees, REV first in even rounds and this tree first in odd
ones (ABBA), with this Python and each tree's own modules first on the path, so the VM's
drifting speed falls on both alike (this machine varies by tens of percent within
minutes) and neither tree always pays for the other's aftermath. Prints, for every row
both trees measure, each tree's runs, their medians and the ratio this/REV (above 1: this
tree measures more; for a time, slower). Both trees run with this virtual environment's packages.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run_suites(tree: Path, only: str, quick: bool) -> dict[str, float]:
    """{"benchmark (unit)": measured} of one `bench.run` in `tree` (its modules first on the
    path)."""
    command = [sys.executable, "-m", "bench.run", "--only", only, "--json"]
    if quick:
        command.append("--quick")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True)
    if done.returncode not in (0, 1):  # 1: a row missed its target, the figures stand
        raise RuntimeError(f"bench.run in {tree} failed ({done.returncode}):\n{done.stderr}")
    rows = json.loads(done.stdout)["rows"]
    return {
        f"{r['benchmark']} ({r['unit']})": float(r["measured"])
        for r in rows
        if _is_number(r["measured"])
    }


def round_order(k: int, base_tree: Path) -> tuple[Path, Path]:
    """The trees of round k: REV first in even rounds, this tree first in odd ones (ABBA),
    so that neither always runs after the other: a run can slow the next (a database's
    vacuum after a suite's writes, a warm or cold page cache), and the machine drifts."""
    return (base_tree, ROOT) if k % 2 == 0 else (ROOT, base_tree)


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def compare(base_runs: list[dict[str, float]], this_runs: list[dict[str, float]]) -> list[dict]:
    """Rows measured in every run of both trees: each tree's runs, medians and this/base."""
    names = [n for n in base_runs[0] if all(n in r for r in base_runs + this_runs)]
    out = []
    for name in names:
        base = [r[name] for r in base_runs]
        this = [r[name] for r in this_runs]
        base_median, this_median = statistics.median(base), statistics.median(this)
        out.append(
            {
                "benchmark": name,
                "base": base,
                "this": this,
                "base_median": base_median,
                "this_median": this_median,
                "ratio": this_median / base_median if base_median else float("nan"),
            }
        )
    return out


def format_table(rows: list[dict], rev: str) -> str:
    lines = [
        f"| benchmark | {rev} (median; runs) | this tree (median; runs) | this / {rev} |",
        "|---|---|---|---|",
    ]
    for r in rows:
        runs = [", ".join(f"{v:.4g}" for v in r[k]) for k in ("base", "this")]
        lines.append(
            f"| {r['benchmark']} | {r['base_median']:.4g} ({runs[0]}) "
            f"| {r['this_median']:.4g} ({runs[1]}) | × {r['ratio']:.3f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rev", help="the revision to compare against (a commit, tag, branch)")
    parser.add_argument("--only", default="handler", help="comma-separated suites of bench.run")
    parser.add_argument("--rounds", type=int, default=5, help="runs of each tree, alternated")
    parser.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    with tempfile.TemporaryDirectory() as tmp:
        base_tree = Path(tmp) / "base"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base_tree), args.rev],
            check=True,
            capture_output=True,
        )
        try:
            base_runs, this_runs = [], []
            for k in range(args.rounds):
                print(f"[ab] round {k + 1} of {args.rounds}", file=sys.stderr, flush=True)
                for tree in round_order(k, base_tree):
                    runs = base_runs if tree == base_tree else this_runs
                    runs.append(run_suites(tree, args.only, args.quick))
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_tree)],
                capture_output=True,
            )
    print(format_table(compare(base_runs, this_runs), args.rev))
    return 0


if __name__ == "__main__":
    sys.exit(main())
