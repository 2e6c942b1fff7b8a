"""A mkdocs hook: the docs' results page is the README's, as ``benchmarks/report.py`` renders it.

``<!-- readme-results -->`` in a page is replaced by the README from its ``## Results`` heading up to
(not including) its ``## Development`` heading: the generated tables and the images, so the site
shows exactly the figures the README shows, never a copy. Links into ``docs/`` are made relative to
the docs folder. A README without those headings fails the build, naming them.
"""
from __future__ import annotations

import re
from pathlib import Path

MARKER = "<!-- readme-results -->"
START, STOP = "## Results", "## Development"


def readme_results(readme: str) -> str:
    """The README's results part, its links into ``docs/`` relative to the docs folder."""
    lines = readme.split("\n")
    try:
        start = lines.index(START)
        stop = lines.index(STOP, start)
    except ValueError as e:
        raise ValueError(f"README.md: the results page needs the headings {START!r} and {STOP!r}") from e
    part = "\n".join(lines[start + 1:stop]).strip("\n")
    return re.sub(r"\]\(docs/", "](", part)


def on_page_markdown(markdown, page, config, files):
    """Fill the marker with the README's results part."""
    if MARKER not in markdown:
        return markdown
    readme = (Path(config.config_file_path).parent / "README.md").read_text(encoding="utf-8")
    return markdown.replace(MARKER, readme_results(readme))
