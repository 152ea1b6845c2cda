"""Two ``quadjax reproduce`` output folders compared value by value (not a timing).

``python benchmarks/compare_runs.py NEW_DIR BASE_DIR [--rtol R]``

``quadjax compare`` with ``--rtol 0 --atol 0`` by default: every value of ``metrics.json`` and
``claims.json`` present in both is compared exactly (the guard "identical on the same machine and
build"), each run's provenance (CPU, its vector features, compiler and flags, kernel path) printed.
``--rtol 1e-9`` applies the cross-machine rule instead (the same claims, non-sensitive metrics
within the tolerance: ``quadjax.compare``). Exit status 1 when the rule is not met.
"""

from __future__ import annotations

import sys

from quadjax.cli import main as cli


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if len(argv) < 2 or argv[0].startswith("-"):
        print(__doc__.split("\n\n")[1].strip(), file=sys.stderr)
        return 2
    if "--rtol" not in argv:
        argv += ["--rtol", "0", "--atol", "0"]
    return cli(["compare", *argv])


if __name__ == "__main__":
    sys.exit(main())
