"""Rewrite the golden JSON files from the current code (see cases.py)."""
import contextlib
import io
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from cases import CASES  # noqa: E402

from modarm.cli import main  # noqa: E402

if __name__ == "__main__":
    root = HERE.parents[1]
    for stem, args in CASES:
        out = HERE / f"{stem}.json"
        with contextlib.redirect_stdout(io.StringIO()):
            status = main([args[0], *[str(root / a) if a.endswith(".yaml") else a for a in args[1:]],
                           "--json", str(out)])
        print(f"{out.name}: exit {status}")
