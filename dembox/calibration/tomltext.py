"""TOML text as the calibration files are written (block files, kinematics files)."""
from __future__ import annotations

import re

_ARRAY = re.compile(r"\[\n((?:[ \t]+[^\[\]\n{}]+,\n)+)\]")


def compact_toml(text: str) -> str:
    """tomli_w's output with every array of plain values on one line: [0.1, 0.2, 0.3]."""
    def one_line(m):
        items = [x.strip().rstrip(",") for x in m.group(1).splitlines() if x.strip()]
        return "[" + ", ".join(items) + "]"
    return _ARRAY.sub(one_line, text)
