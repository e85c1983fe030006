"""Copy the generated tables into the README, verbatim, between markers, so the README never carries a
table typed by hand. `python -m pipeline.reports.readme` rewrites the blocks; `readme_blocks_current`
says whether they match reports/."""

from __future__ import annotations

import re
from pathlib import Path

TABLES = {
    "table2": "reports/table2.md",
    "table3": "reports/table3.md",
    "episode_end": "reports/experiments/episode_end/comparison.md",  # scripts/compare_protocols.py
    "episode_end_versus": "reports/experiments/episode_end/versus.md",
}


def table_body(md: str) -> str:
    """A generated table file from its first table row on: the tables, the tests and their verdict lines."""
    lines = md.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("|")), None)
    if start is None:
        raise ValueError("no table in the generated file")
    return "\n".join(lines[start:]).strip() + "\n"


def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- {name}:start -->\n)(.*?)(<!-- {name}:end -->)", re.S)


def spliced(readme: str, root: Path = Path(".")) -> str:
    for name, path in TABLES.items():
        pat = _pattern(name)
        if not pat.search(readme):
            raise ValueError(f"README has no <!-- {name}:start --> ... <!-- {name}:end --> block")
        body = table_body((root / path).read_text())
        readme = pat.sub(lambda m: m.group(1) + body + m.group(3), readme)
    return readme


def readme_blocks_current(root: Path = Path(".")) -> bool:
    readme = (root / "README.md").read_text()
    return spliced(readme, root) == readme


if __name__ == "__main__":
    path = Path("README.md")
    path.write_text(spliced(path.read_text()))
    print("README.md: tables copied from", ", ".join(TABLES.values()))
