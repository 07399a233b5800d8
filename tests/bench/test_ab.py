"""bench.ab: the two trees' runs paired by row, their medians and ratio; a whole A/B of
this tree against HEAD."""

import shutil
import subprocess

import pytest

from bench import ab

pytestmark = pytest.mark.slow


def test_rows_of_both_trees_are_paired_with_their_medians_and_ratio():
    base = [{"a (s)": 1.0, "b (s)": 5.0}, {"a (s)": 3.0, "b (s)": 5.0}, {"a (s)": 2.0}]
    this = [{"a (s)": 4.0, "c (s)": 1.0}, {"a (s)": 2.0}, {"a (s)": 3.0}]
    rows = ab.compare(base, this)
    # b is missing from a run and c from the base: only a is compared
    assert [r["benchmark"] for r in rows] == ["a (s)"]
    (row,) = rows
    assert row["base"] == [1.0, 3.0, 2.0] and row["this"] == [4.0, 2.0, 3.0]
    assert row["base_median"] == 2.0 and row["this_median"] == 3.0 and row["ratio"] == 1.5
    table = ab.format_table(rows, "v1")
    assert "| a (s) | 2 (1, 3, 2) | 3 (4, 2, 3) | × 1.500 |" in table


def test_rounds_alternate_which_tree_runs_first(tmp_path):
    # ABBA: neither tree always runs after the other (and pays for its aftermath)
    orders = [ab.round_order(k, tmp_path) for k in range(4)]
    assert orders == [(tmp_path, ab.ROOT), (ab.ROOT, tmp_path)] * 2


def test_an_ab_of_this_tree_against_head_runs_both_and_cleans_up(capsys):
    inside = subprocess.run(
        ["git", "-C", str(ab.ROOT), "rev-parse", "--is-inside-work-tree"],
        capture_output=True,
        text=True,
    )
    if shutil.which("git") is None or inside.stdout.strip() != "true":
        pytest.skip("bench.ab needs a git checkout (git worktree); this tree is not one")
    before = subprocess.run(
        ["git", "-C", str(ab.ROOT), "worktree", "list"], capture_output=True, text=True
    ).stdout
    assert ab.main(["HEAD", "--only", "handler", "--quick", "--rounds", "1"]) == 0
    table = capsys.readouterr().out
    rows = [line for line in table.splitlines() if line.startswith("| stream handler")]
    assert len(rows) >= 3 and all("µs per frame" in line and "× " in line for line in rows)
    after = subprocess.run(
        ["git", "-C", str(ab.ROOT), "worktree", "list"], capture_output=True, text=True
    ).stdout
    assert after == before  # the temporary worktree is gone
