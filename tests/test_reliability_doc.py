"""docs/reliability.md stays true: every test it names exists, every row names one, and its counts are
the sums of its tables."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "reliability.md").read_text()
REF = re.compile(r"`(tests/[\w/]+\.py)::(\w+)`")
COUNTED = {  # the counts table's rows -> the sections they add up
    "faults injected into the robot loop": ["Robot loop faults"],
    "faults injected into the session log": ["Session log faults"],
    "faults injected into sweeps and the command server": ["Sweep and server faults"],
    "bad inputs": ["Bad inputs: the P_ext command socket", "Bad inputs: P_ext from the scenario file, the option and the API; the loop's bounds",
                   "Bad inputs: the command line", "Bad inputs: sweeps"],
}


def _sections() -> dict[str, str]:
    return {part.split("\n", 1)[0].strip(): part.split("\n", 1)[1] for part in DOC.split("\n## ")[1:]}


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _numbered_rows(body: str) -> list[list[str]]:
    return [_cells(x) for x in body.splitlines() if re.match(r"\|\s*\d+\s*\|", x)]


def test_every_test_named_exists():
    refs = REF.findall(DOC)
    assert len(refs) > 50
    for path, name in refs:
        src = (ROOT / path).read_text()
        assert re.search(rf"^def {name}\(", src, re.M), f"{path}::{name} is not a test there"


def test_every_row_names_its_test_and_the_counts_are_the_sums():
    sections = _sections()
    counts = {_cells(x)[0]: _cells(x)[1:] for x in sections["Counts"].splitlines()
              if x.startswith("| ") and not x.startswith("| |")}
    for label, heads in COUNTED.items():
        rows = [r for h in heads for r in _numbered_rows(sections[h])]
        assert rows and all(REF.search(r[-1]) for r in rows), label
        total = sum(int(r[0]) for r in rows)
        tried, handled = counts[label]
        assert int(tried) == total and handled.startswith(f"{total} "), (label, total, counts[label])
    assert counts["rows lost"][0] == "0"
