"""The README's findings quote the committed reports: every ``mean [low, high]`` of a finding
is in the report that the finding links to."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NUMBER = r"[+-]?\d+\.\d"
ESTIMATE = re.compile(rf"{NUMBER} \[{NUMBER}, {NUMBER}\]")
LINK = re.compile(r"\]\((results/[\w/]+\.md)\)")


def findings() -> list[str]:
    """The bullets of the README's "What we found" section."""
    readme = (REPO / "README.md").read_text()
    section = readme.split("## What we found", 1)[1].split("\n## ", 1)[0]
    return [line for line in section.splitlines() if line.startswith("- ")]


def test_every_finding_quotes_its_linked_report():
    lines = findings()
    assert 5 <= len(lines) <= 6
    for line in lines:
        links, quoted = LINK.findall(line), ESTIMATE.findall(line)
        assert len(links) == 1 and quoted, f"a finding needs one report link and a CI: {line}"
        report = (REPO / links[0]).read_text().replace("% [", " [")  # CROSSCHECK: "98.8% [..]"
        missing = [q for q in quoted if q not in report]
        assert not missing, f"{links[0]} holds none of {missing}"
