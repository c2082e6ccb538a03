"""tools/validation.py renders docs/validation.md from the benchmarks' records (benchmarks/_record.py)."""

from __future__ import annotations

import copy
import difflib
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


validation = _load("tools_validation", ROOT / "tools" / "validation.py")

MACHINE = {"cpu": "Test CPU 3000", "cores": 2, "load_average_1min": 0.5, "python": "3.11.7", "numpy": "1.26.4",
           "scipy": "1.11.4", "opencv": "4.9.0", "platform": "Linux-test"}
RECORDS = [
    {"benchmark": "bench_extract",
     "figures": [{"name": "decode loop, 40 frames 1600 x 1200 (median of 3)", "value": 21.5, "unit": "ms/frame"},
                 {"name": "ratio extract / decode (target <= 1.25)", "value": 1.12, "unit": ""},
                 {"name": "mild right: usable frames", "value": "16 of 16", "unit": ""}],
     "command": ".venv/bin/python benchmarks/bench_extract.py --speed-only --json benchmarks/results/bench_extract.json",
     "commit": {"hash": "0123456789abcdef0123456789abcdef01234567", "dirty": False}, "machine": MACHINE},
    {"benchmark": "bench_identify",
     "figures": [{"name": "'good' noise: C_L output-error / Cramer-Rao bound (goal <= 1.2)", "value": 1.03,
                  "unit": ""},
                 {"name": "'good' noise: output-error fits converged", "value": "20 of 20", "unit": ""},
                 {"name": "a figure not measured", "value": None, "unit": "s"}],
     "command": ".venv/bin/python benchmarks/bench_identify.py --json benchmarks/results/bench_identify.json",
     "commit": {"hash": "fedcba9876543210fedcba9876543210fedcba98", "dirty": True}, "machine": MACHINE},
]


def _write(folder: Path, records) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for r in records:
        (folder / f"{r['benchmark']}.json").write_text(json.dumps(r, indent=1))
    return folder


def test_every_record_figure_and_command_appear(tmp_path):
    text = validation.render(validation.load_records(_write(tmp_path / "results", RECORDS)))
    for r in RECORDS:
        assert f"`{r['command']}`" in text
        assert r["commit"]["hash"][:12] in text
        for f in r["figures"]:
            assert f"| {f['name']} | {validation.format_value(f['value'], f['unit'])} |" in text
    assert "| a figure not measured | not measured s |" in text
    assert "with uncommitted changes to the code" in text      # bench_identify's record is dirty
    assert "Test CPU 3000, 2 cores" in text and "OpenCV 4.9.0" in text
    # every benchmark has its section, in the fixed order; those without a record say so
    heads = [line for line in text.splitlines() if line.startswith("## ")]
    assert [h.rsplit("`", 2)[1] for h in heads] == [b[0] for b in validation.BENCHMARKS]
    assert text.count("No record.") == len(validation.BENCHMARKS) - len(RECORDS)


def test_a_rerun_changes_only_the_figures(tmp_path):
    first = validation.render(validation.load_records(_write(tmp_path / "a", RECORDS)))
    rerun = copy.deepcopy(RECORDS)
    rerun[0]["figures"][0]["value"] = 23.25
    rerun[1]["figures"][0]["value"] = 0.98
    rerun[0]["machine"] = dict(MACHINE, load_average_1min=1.75)      # the load is a figure of the run
    second = validation.render(validation.load_records(_write(tmp_path / "b", rerun)))
    changed = [line for line in difflib.ndiff(first.splitlines(), second.splitlines()) if line[:2] in ("- ", "+ ")]
    assert changed == [
        "- | decode loop, 40 frames 1600 x 1200 (median of 3) | 21.5 ms/frame |",
        "+ | decode loop, 40 frames 1600 x 1200 (median of 3) | 23.25 ms/frame |",
        "- | 1-min load average when the record was written | 0.5 |",
        "+ | 1-min load average when the record was written | 1.75 |",
        "- | 'good' noise: C_L output-error / Cramer-Rao bound (goal <= 1.2) | 1.03 |",
        "+ | 'good' noise: C_L output-error / Cramer-Rao bound (goal <= 1.2) | 0.98 |",
    ]
    assert validation.render(validation.load_records(tmp_path / "a")) == first     # and the same records, the same text


def test_a_file_that_is_not_a_record_is_refused(tmp_path):
    (tmp_path / "x.json").write_text('{"figures": []}')
    with pytest.raises(ValueError, match="not a benchmark record"):
        validation.load_records(tmp_path)


def test_the_record_writer_gives_the_shape_the_document_reads(tmp_path):
    record = _load("benchmarks_record", ROOT / "benchmarks" / "_record.py")
    fig = record.Figures()
    fig.add("a time", 1.5, "s")
    fig.add("not finite", float("nan"))
    doc = record.write(tmp_path / "results" / "bench_x.json", "bench_x", fig, {"detail": [1, 2]},
                       argv=["--seeds", "3", "--json", "out.json"])
    assert doc["command"].endswith("benchmarks/bench_x.py --seeds 3 --json out.json")
    assert set(doc["machine"]) >= {"cpu", "cores", "python", "numpy", "scipy", "opencv"}
    assert doc["commit"]["hash"] is None or len(doc["commit"]["hash"]) == 40
    assert doc["figures"][1]["value"] is None
    text = validation.render(validation.load_records(tmp_path / "results"))
    assert "## bench_x (`bench_x`)" in text and "| a time | 1.5 s |" in text


def test_the_committed_document_is_what_the_committed_records_give():
    assert (ROOT / "docs" / "validation.md").read_text() == validation.render(
        validation.load_records(ROOT / "benchmarks" / "results")), "run .venv/bin/python tools/validation.py"
