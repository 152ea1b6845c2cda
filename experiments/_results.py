"""What the experiments share: writing a result table (Markdown) and its record (JSON)."""

from __future__ import annotations

import json
import os


def write_results(out: str, name: str, lines: list, record) -> None:
    """``out/name.md`` (the table's ``lines``) and ``out/name.json`` (``record``), then the
    table on stdout."""
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, f"{name}.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(os.path.join(out, f"{name}.json"), "w") as f:
        json.dump(record, f, indent=1)
    print("\n".join(lines))
