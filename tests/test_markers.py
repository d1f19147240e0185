"""The suite's split (README, "Tests"): every integration test that runs a team in real time
is marked ``realtime``, so that the second part of the test command runs it alone.

Judged independently of the marking rule in conftest.py: from the test functions' source,
any integration test whose body names the real-time mode (the string "realtime", or the
helper that makes a real-time copy of a scenario) must be collected with the marker, for at
least one of its parameter sets.
"""

import ast
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).parent


def _is_integration(node: ast.FunctionDef, module_marked: bool) -> bool:
    marks = {ast.unparse(d) for d in node.decorator_list}
    return module_marked or any("mark.integration" in m for m in marks)


def _names_real_time(node: ast.FunctionDef) -> bool:
    for sub in ast.walk(node):
        if isinstance(sub, ast.Constant) and sub.value == "realtime":
            return True
        if isinstance(sub, ast.Name) and sub.id == "realtime_copy":
            return True
    return False


def _real_time_tests() -> set[str]:
    found = set()
    for path in sorted(TESTS.glob("test_*.py")):
        tree = ast.parse(path.read_text())
        module_marked = any(isinstance(n, ast.Assign) and ast.unparse(n.targets[0]) == "pytestmark"
                            and "integration" in ast.unparse(n.value) for n in tree.body)
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.name.startswith("test_") \
                    and _is_integration(node, module_marked) and _names_real_time(node):
                found.add(f"{path.name}::{node.name}")
    return found


def test_every_real_time_integration_test_is_marked_realtime():
    expected = _real_time_tests()
    assert len(expected) >= 8  # the scan finds the real-time tests there are
    r = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "realtime",
                        "-p", "no:cacheprovider", str(TESTS)], capture_output=True, text=True,
                       timeout=300, cwd=TESTS.parent)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    marked = {line.split("[")[0].replace("tests/", "") for line in r.stdout.splitlines() if "::" in line}
    assert expected - marked == set(), f"real-time integration tests not marked realtime: {expected - marked}"
