"""mkdocs hooks: the docs site shows the figures committed in ``benchmarks/results/``.

The results pages link those figures by their path in the repository (``../../benchmarks/
results/x.png`` from ``docs/results/``), which GitHub and the docs tests read as it is. The
site is built from ``docs/`` alone, so ``on_files`` adds every PNG of ``benchmarks/results/``
to it under the same path, and ``on_page_markdown`` rewrites each such link to that place.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent
RESULTS = "benchmarks/results"
_LINK = re.compile(r"\]\(([^)\s#]+\.png)\)")


def on_files(files, config):
    for path in sorted((ROOT / RESULTS).rglob("*.png")):
        files.append(File(path.relative_to(ROOT).as_posix(), src_dir=str(ROOT), dest_dir=config["site_dir"],
                          use_directory_urls=config["use_directory_urls"]))
    return files


def site_link(page_uri: str, target: str) -> str:
    """``target`` as linked from the page ``page_uri`` (relative to docs/) on disk, moved to its
    place on the site where it is a committed result figure; any other link unchanged."""
    here = posixpath.dirname(page_uri)
    on_disk = posixpath.normpath(posixpath.join("docs", here, target))
    if not on_disk.startswith(RESULTS + "/"):
        return target
    return posixpath.relpath(on_disk, here or ".")


def on_page_markdown(markdown, page, config, files):
    return _LINK.sub(lambda m: f"]({site_link(page.file.src_uri, m.group(1))})", markdown)
