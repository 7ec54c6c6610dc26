"""Texts a reader outside the team can place: results and references are named by date and
commit, never by the team's working sessions ("session 9"), which nobody else can look up."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LABEL = re.compile(r"\bsessions? \d+|\bsession-\d+|\bthis session\b|\blast session\b", re.IGNORECASE)


def test_no_text_is_labelled_by_a_session():
    files = [ROOT / "README.md", *ROOT.glob("benchmarks/*.md"), *ROOT.glob("docs/**/*.md")]
    files += [p for d in ("bridge", "splat_cpu", "avatar", "benchmarks", "examples", "tests") for p in (ROOT / d).rglob("*.py")]
    found = [f"{p.relative_to(ROOT)}:{n}" for p in files for n, line in enumerate(p.read_text().splitlines(), 1)
             if LABEL.search(line) and p.name != "test_texts.py"]
    assert not found, found
