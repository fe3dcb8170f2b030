"""The test command itself: CI runs the README's, and it ends with pytest's summary line."""

import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    readme = (REPO / "README.md").read_text()
    cmd = re.search(r"# 2\. the tests.*\n.*&& (python -m pytest[^\n]*)", readme).group(1).strip()
    ci = [ln.strip() for ln in (REPO / ".ci" / "run").read_text().splitlines()
          if ln.strip() and not ln.strip().startswith("#")]
    assert ci[-1] == cmd


def test_pytest_prints_its_summary_line_with_one_q():
    """setup.cfg's addopts and the usual `-q` together must not hide "N passed in S s"."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_clock.py"],
                         cwd=REPO, capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert re.search(r"^\d+ passed in [\d.]+s", res.stdout, re.M), res.stdout[-2000:]
