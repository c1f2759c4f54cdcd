"""The benchmark scripts still run against the library as it is (a short run on the tiny mesh)."""

import re
import subprocess
import sys

from conftest import ROOT


def test_bench_preconditioner_prints_its_table_and_the_price_of_a_factorization():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_preconditioner.py"), "--mesh", "tiny",
                          "--steps", "3", "--lags", "2"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [line for line in out.stdout.splitlines() if re.match(r"\s+\d+ \|", line)]
    assert len(rows) == 2
    fresh = [int(r.split("|")[1]) for r in rows]
    assert all(1 <= f <= 5 for f in fresh)  # a factor of the step's own matrix converges in a few iterations
    price = re.search(r"a factorization costs ([\d.]+) iterations", out.stdout)
    assert price and float(price.group(1)) > 0
