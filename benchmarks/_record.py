"""The record a benchmark writes with ``--json PATH``: one shape for all of them.

    {"benchmark": "bench_extract",
     "figures": [{"name": "...", "value": 1.23, "unit": "s"}, ...],   # what the benchmark measured, in order
     "details": {...},                                                # optional: everything else it computed
     "command": ".venv/bin/python benchmarks/bench_extract.py --speed-only --json ...",
     "commit": {"hash": "<git rev-parse HEAD>", "dirty": false},
     "machine": {"cpu": "...", "cores": 2, "load_average_1min": 1.0, "python": "3.11.7",
                 "numpy": "...", "scipy": "...", "opencv": "...", "platform": "..."}}

``dirty``: the code that makes the figures (src/, synth/, benchmarks/ but its results/, tests/,
setup.py, pyproject.toml) differs from the commit: the figures are then of uncommitted code. tools/validation.py renders a folder of these records
(default benchmarks/results/) as docs/validation.md.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CODE = ("src", "synth", "benchmarks", "tests", "setup.py", "pyproject.toml")   # what the figures depend on


class Figures:
    """The figures of one run, in the order they were measured (each a name, a value and a unit)."""

    def __init__(self) -> None:
        self.rows: list[dict] = []

    def add(self, name: str, value, unit: str = "") -> None:
        if isinstance(value, float) and not math.isfinite(value):
            value = None                      # JSON has no NaN: "not measured"
        elif hasattr(value, "item"):          # a NumPy scalar
            value = value.item()
        self.rows.append({"name": name, "value": value, "unit": unit})


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def commit() -> dict:
    head = _git("rev-parse", "HEAD")
    changes = _git("status", "--porcelain", "--untracked-files=no", "--", *CODE, ":(exclude)benchmarks/results")
    return {"hash": head or None, "dirty": bool(changes)}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    import cv2
    import numpy
    import scipy
    return {"cpu": _cpu_model(), "cores": os.cpu_count(),
            "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
            "python": platform.python_version(), "numpy": numpy.__version__, "scipy": scipy.__version__,
            "opencv": cv2.__version__, "platform": platform.platform()}


def command_line(benchmark: str, argv: list[str] | None = None) -> str:
    """The command as typed from the repository's root: the interpreter (relative to the root when inside
    it), benchmarks/<benchmark>.py and its arguments (``argv``, default this process's)."""
    args = list(sys.argv[1:] if argv is None else argv)
    exe = Path(sys.executable)
    try:
        exe_text = str(exe.relative_to(ROOT))
    except ValueError:
        exe_text = "python3"
    return shlex.join([exe_text, f"benchmarks/{benchmark}.py", *map(str, args)])


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return _jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


def record(benchmark: str, figures: Figures | list, details: dict | None = None, argv: list[str] | None = None) -> dict:
    rows = figures.rows if isinstance(figures, Figures) else list(figures)
    doc = {"benchmark": benchmark, "figures": _jsonable(rows)}
    if details:
        doc["details"] = _jsonable(details)
    doc.update(command=command_line(benchmark, argv), commit=commit(), machine=machine())
    return doc


def write(path: str | Path, benchmark: str, figures: Figures | list, details: dict | None = None,
          argv: list[str] | None = None) -> dict:
    """Write the record of this run to ``path`` (folders made); returns it. ``argv``: the arguments the
    benchmark's main was given, when not this process's (a test calling main(argv))."""
    doc = record(benchmark, figures, details, argv)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    print(f"record written to {path}")
    return doc
