"""The short version of benchmarks/bench_identify.py (2 seeds, good measurement)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_identify.py"


def test_short_benchmark():
    spec = importlib.util.spec_from_file_location("bench_identify", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    a = bench.accuracy("good", seeds=range(100, 102))
    assert a["n"] == 2 and a["converged"] == 2
    # output-error beats the seed's method on both coefficient functions (the full
    # benchmark measures by how much) and stays near its bound: with 2 seeds the
    # ratio's own spread is ~40 %, so 1.8 rather than the 1.2 goal of 20 seeds
    assert a["oe"][0] < a["ee"][0] and a["oe"][1] < a["ee"][1]
    assert a["oe"][0] < 1.8 * a["bound"][0] and a["oe"][1] < 1.8 * a["bound"][1]
