"""`make bench` / `python -m benchmarks`: the benchmark scripts and what each measures.

Each is run by hand (they take minutes, some need LeRobot's venv or a GPU); the README's
"Benchmarks" section gives the commands and the figures measured.
"""

from __future__ import annotations

import ast
from pathlib import Path


def main() -> int:
    here = Path(__file__).parent
    for p in sorted(here.glob("*.py")):
        if p.name.startswith("_"):
            continue
        doc = ast.get_docstring(ast.parse(p.read_text())) or ""
        print(f"benchmarks/{p.name:20s} {doc.strip().splitlines()[0] if doc.strip() else ''}")
    print("\nrun one: .venv/bin/python benchmarks/NAME.py --help")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
