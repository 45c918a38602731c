"""The stability matrix (scripts/bench/stability.py --quick) ends with every case right (issue 6).

One run of the quick subset (about 2-3 minutes on 2 cores): exit status 0,
the CSV has a row per quick case (at least 20), every row's status is ok,
and the Markdown table matches it. A failing case's row says what went
wrong; the assertion message prints the rows that did not end ok.
"""
import csv
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "bench" / "stability.py"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stability")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), "--quick"], cwd=ROOT,
                          capture_output=True, text=True, timeout=900)
    rows = list(csv.DictReader(open(out / "stability.csv"))) if (out / "stability.csv").exists() else []
    return proc, rows, out


def _quick_names():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--list", "--quick"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return [line.split()[0] for line in proc.stdout.splitlines() if line.strip()]


def test_quick_matrix_passes(quick_run):
    proc, rows, out = quick_run
    bad = [f"{r['case']}: {r['status']}: {r['actual']}" for r in rows if r["status"] != "ok"]
    assert proc.returncode == 0, "\n".join(bad) or proc.stdout[-3000:] + proc.stderr[-3000:]
    assert not bad


def test_quick_matrix_rows(quick_run):
    proc, rows, out = quick_run
    names = _quick_names()
    assert len(names) >= 20
    assert [r["case"] for r in rows] == names
    for r in rows:
        assert r["inputs"] and r["expected"] and r["actual"], r
        assert float(r["seconds"]) <= float(r["budget_s"]) + 5
    md = (out / "stability.md").read_text()
    assert all(f"| {n} |" in md for n in names)


def test_refuses_unknown_case(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path), "--only", "no_such_case"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "no_such_case" in proc.stderr
