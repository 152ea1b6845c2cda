"""Two ``quadjax reproduce`` output folders compared value by value (not a timing).

``python benchmarks/compare_runs.py NEW_DIR BASE_DIR``

Every value of ``metrics.json`` and ``claims.json`` (provenance left out) present in both is
compared exactly; a differing number is printed with its relative difference. Keys only one side
has (a newer metric, say) are counted apart. Exit status 1 when a shared value differs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _flat(d, prefix=""):
    if isinstance(d, dict):
        for k, v in d.items():
            if k != "provenance":
                yield from _flat(v, f"{prefix}/{k}")
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _flat(v, f"{prefix}[{i}]")
    else:
        yield prefix, d


def _same(x, y) -> bool:
    return x == y or (isinstance(x, float) and isinstance(y, float) and x != x and y != y)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__.split("\n\n")[1].strip(), file=sys.stderr)
        return 2
    new, base = map(Path, argv)
    status = 0
    for name in ("metrics.json", "claims.json"):
        a = dict(_flat(json.loads((new / name).read_text())))
        b = dict(_flat(json.loads((base / name).read_text())))
        shared = sorted(set(a) & set(b))
        numeric = [k for k in shared if isinstance(b[k], (int, float)) and not isinstance(b[k], bool)]
        differ = [k for k in shared if not _same(a[k], b[k])]
        for k in differ:
            x, y = a[k], b[k]
            rel = ""
            if k in numeric and isinstance(x, (int, float)):
                rel = f" (relative {abs(x - y) / max(abs(y), 1e-300):.2e})"
            print(f"  {name}{k}: {x!r} vs {y!r}{rel}")
        only = len(set(a) ^ set(b))
        print(f"{name}: {len(shared)} shared values ({len(numeric)} numeric), {len(differ)} differ; "
              f"{only} only on one side")
        status |= bool(differ)
    return status


if __name__ == "__main__":
    sys.exit(main())
