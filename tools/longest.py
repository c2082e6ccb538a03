"""The package's longest modules and functions, by lines (issue 26's limits: modules under about 800
lines, functions under about 100).

    .venv/bin/python tools/longest.py [--top 10] [ROOT ...]      (default ROOT: src/dropfilm)
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def functions(path: Path):
    """(lines, qualified name, first line) of every function and method in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []

    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{prefix}{child.name}"
                out.append((child.end_lineno - child.lineno + 1, name, child.lineno))
                walk(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                walk(child, f"{prefix}{child.name}.")
    walk(tree, "")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="*", type=Path, default=[ROOT / "src" / "dropfilm"])
    ap.add_argument("--top", type=int, default=10)
    args = ap.parse_args(argv)
    files = sorted(p for r in args.roots for p in (r.rglob("*.py") if r.is_dir() else [r]))
    mods = sorted(((len(p.read_text(encoding="utf-8").splitlines()), p) for p in files), reverse=True)
    funcs = sorted(((n, f"{p.relative_to(ROOT) if p.is_relative_to(ROOT) else p}:{line} {name}")
                    for p in files for n, name, line in functions(p)), reverse=True)
    print(f"the {args.top} longest modules (lines):")
    for n, p in mods[:args.top]:
        print(f"  {n:5d}  {p.relative_to(ROOT) if p.is_relative_to(ROOT) else p}")
    print(f"the {args.top} longest functions (lines):")
    for n, where in funcs[:args.top]:
        print(f"  {n:5d}  {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
