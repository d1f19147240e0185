"""The benchmark command: rows, JSON keys, skip reasons and the scaling figure."""

import json
import subprocess
import sys

from sdpteam.bench import parse_sizes, random_team

import pytest
from sdpteam.errors import InvalidInput


def test_random_teams_are_reproducible_and_feasible():
    from coordinator import Controller

    a, b = random_team(20, 4, seed=3), random_team(20, 4, seed=3)
    assert (a.state.positions == b.state.positions).all()
    assert (random_team(20, 4, seed=4).state.positions != a.state.positions).any()
    ctrl = Controller(a.robots, a.shape, a.params, 0.1, goal=a.goal)
    assert ctrl.validate(a.state, a.obstacles).ok


def test_bench_json_rows(tmp_path):
    fig = tmp_path / "scaling.png"
    r = subprocess.run([sys.executable, "-m", "sdpteam", "bench", "--sizes", "5x2,52x2", "--epochs", "2",
                        "--json", "--figure", str(fig)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert len(rows) == 6
    keys = {"robots", "obstacles", "formulation", "median_ms", "p90_ms", "iterations",
            "certified_fraction", "default"}
    assert all(keys <= set(row) for row in rows)
    small = [row for row in rows if row["robots"] == 5]
    assert all(row["median_ms"] > 0 and row["certified_fraction"] == 1.0 for row in small)
    assert [row["formulation"] for row in rows if row["default"]] == ["clarabel_sparse"] * 2
    big = {row["formulation"]: row for row in rows if row["robots"] == 52}
    assert big["cvxpy_dense"]["skipped"] and big["cvxpy_dense"]["median_ms"] is None
    assert big["clarabel_sparse"]["skipped"] is None and big["clarabel_sparse"]["median_ms"] > 0
    assert fig.stat().st_size > 10_000


def test_bad_sizes_are_refused():
    with pytest.raises(InvalidInput, match="'10by5' is not ROBOTSxOBSTACLES"):
        parse_sizes("10x5,10by5")
    r = subprocess.run([sys.executable, "-m", "sdpteam", "bench", "--sizes", "0x1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "need at least one robot" in r.stderr


@pytest.mark.parametrize("flag, value, message", [("--epochs", "0", "--epochs: need at least 1"),
                                                   ("--budget", "-1", "--budget: need a positive")])
def test_bad_epochs_and_budget_are_refused(flag, value, message):
    r = subprocess.run([sys.executable, "-m", "sdpteam", "bench", "--sizes", "3x1", flag, value],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
