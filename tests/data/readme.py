"""The README's own-data examples, as the tests run them (so the README shows what is tested)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def readme_yaml(first_line: str) -> str:
    """The README's ```yaml block whose first line is `first_line` (a comment naming the example)."""
    blocks = re.findall(r"```yaml\n(.*?)```", README.read_text(), flags=re.S)
    found = [b for b in blocks if b.splitlines()[0].strip() == first_line]
    assert len(found) == 1, f"README has {len(found)} yaml blocks starting {first_line!r}"
    return found[0]


ROBOMIMIC = "# robomimic: one file, its splits named by filter keys"
LEROBOT = "# LeRobot: a dataset's root and the episodes of each split"
