"""tools/longest.py counts modules' and functions' lines (methods and nested functions by their
qualified names)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
import longest  # noqa: E402


def test_functions_are_measured_by_their_lines(tmp_path, capsys):
    src = tmp_path / "m.py"
    src.write_text("def a():\n    return 1\n\n\nclass K:\n    def b(self):\n        x = 1\n\n"
                   "        def inner():\n            return x\n        return inner\n")
    assert sorted(longest.functions(src)) == [(2, "K.b.inner", 9), (2, "a", 1), (6, "K.b", 6)]
    assert longest.main([str(src), "--top", "2"]) == 0
    out = capsys.readouterr().out
    assert out.split("functions (lines):")[0].strip().splitlines()[1].split()[0] == "11"   # the module
    lines = out.split("functions (lines):")[1].strip().splitlines()
    assert len(lines) == 2 and lines[0].split()[0] == "6" and lines[0].endswith("K.b")
