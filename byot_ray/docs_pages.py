"""The command line of a generated documentation page (the configuration reference, the index
of result files): write it, or with ``--check`` say whether the committed page is current."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable


def page_cli(prog: str, description: str, render: Callable[[], str], page: Path,
             argv: list[str] | None = None) -> int:
    """``prog [--check] [--out PAGE]``: write ``render()`` to the page, or exit 1 if it differs."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--check", action="store_true", help="exit 1 if the committed page differs from a fresh one")
    p.add_argument("--out", default=str(page), help=f"the page to write (default: {page})")
    a = p.parse_args(argv)
    text, out = render(), Path(a.out)
    if a.check:
        if not out.exists() or out.read_text() != text:
            print(f"{out} is stale: run .venv/bin/python {prog}", file=sys.stderr)
            return 1
        return 0
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")
    return 0
