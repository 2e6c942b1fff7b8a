"""A mkdocs hook: the notebooks in ``notebooks/`` become the docs' tutorials, as they are in the repository.

Every ``notebooks/*.ipynb`` that exists when the docs are built is added to the site (mkdocs-jupyter
renders it; nothing is copied into ``docs/``) and listed under "Tutorials" in the navigation, titled
by its first Markdown heading, so a notebook added later appears without an edit here.
"""
from __future__ import annotations

import json
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

SECTION = "Tutorials"


def _notebooks(config) -> list[Path]:
    return sorted((Path(config.config_file_path).parent / "notebooks").glob("*.ipynb"))


def _title(path: Path) -> str:
    """The notebook's first Markdown heading, or its file name."""
    try:
        cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
    except (OSError, ValueError, KeyError):
        return path.stem
    for cell in cells:
        if cell.get("cell_type") == "markdown":
            for line in "".join(cell.get("source", [])).splitlines():
                if line.startswith("#"):
                    return line.lstrip("#").strip()
    return path.stem


def on_config(config):
    """List every notebook under the "Tutorials" section of the navigation (created at the end if absent)."""
    entries = [{_title(p): f"notebooks/{p.name}"} for p in _notebooks(config)]
    nav = config.nav if config.nav is not None else []
    for item in nav:
        if isinstance(item, dict) and SECTION in item:
            item[SECTION] = [e for e in (item[SECTION] or []) if not str(e).endswith(".ipynb")] + entries
            break
    else:
        nav.append({SECTION: entries})
    config.nav = nav
    return config


@event_priority(100)  # before mkdocs-jupyter's on_files turns .ipynb files into pages
def on_files(files, config):
    """Add the notebooks, read from ``notebooks/`` in place."""
    root = Path(config.config_file_path).parent
    for path in _notebooks(config):
        files.append(File(f"notebooks/{path.name}", str(root), config.site_dir, config.use_directory_urls))
    return files
