"""The native kernels' arithmetic against a baseline commit's, instruction by instruction (not a
timing).

``python benchmarks/check_codegen.py [--base HEAD] [--base-dir /tmp/codegen_base] [--allow NAME ...]``

Builds the stock kernels (``quadrotor.cc`` with ``ocp_step.cc``, and ``mpc/riccati.cc``) of this
checkout and of the baseline (a ``git worktree`` of it, created when missing; each build has its own
cache key), disassembles both with ``objdump`` and compares, function by function (by name), the
sequence of floating-point arithmetic instructions: multiplies, adds, subtracts, fused
multiply-adds, divides, square roots, minima and maxima, scalar and vector.

Why: the kernels are built with ``-O3 -march=native``, so GCC fuses a product and a sum into one
FMA (one rounding instead of two) where it sees both, and on AMD Zen it leaves 256-bit and narrower
accumulations that run around a loop unfused (``--param avoid-fma-max-bits=256``, the
``-mtune=znver*`` default). What it sees depends on what it inlined and unrolled, which depends on
the rest of the translation unit: an edit to one function can move the bits of another whose source
did not change (docs/performance.md, "The bits of unchanged code"). A function whose sequence is
unchanged rounds as before; the ones listed changed, and are the ones to check by their outputs
(the functions edited on purpose: ``--allow`` names them, by substring). Exit status 1 when a
function not allowed changed. A function whose parameter list changed (and nothing else of its
name) is compared under its new name; the three operand forms of one fused multiply-add
(``vfmadd132`` / ``213`` / ``231``: which register holds the addend) compare as one. "reordered"
means the same instructions in another order: the scheduler's, or sums in another order, which
only the outputs tell apart.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_ARITH = re.compile(
    r"^v?(fn?m(add|sub)(sub|add)?\d*[ps][sd]|(mul|add|sub|div|sqrt|min|max)[ps][sd])$"
)
# vfmadd132 / 213 / 231 (and the sub / nmadd forms) are one fused multiply-add each; the digits
# say which register holds the addend, which is register allocation, not arithmetic: a * b + c
# rounds once whichever operand is where. So the forms compare as one.
_FMA_FORM = re.compile(r"^(v?fn?m(?:add|sub)(?:sub|add)?)\d+")
_BUILD = (
    "import jax; jax.config.update('jax_enable_x64', True)\n"
    "from quadjax import native_model\n"
    "from quadjax.mpc import native\n"
    "for lib in (native_model.LIBRARY, native.RICCATI):\n"
    "    reason = lib.unavailable_reason()\n"
    "    assert reason is None, reason\n"
    "    print(lib.name, lib.library_path())\n"
)


def build(checkout: Path) -> dict[str, Path]:
    """The stock kernel libraries of ``checkout``, built (in a child process importing it)."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    out = subprocess.run(
        [sys.executable, "-c", _BUILD], cwd=checkout, env=env, check=True, capture_output=True,
        text=True,
    ).stdout
    return {name: Path(path) for name, path in (line.split() for line in out.splitlines())}


def arithmetic(library: Path) -> dict[str, list[str]]:
    """Each function of ``library`` (its demangled name; repeats numbered) -> its floating-point
    arithmetic instructions, in order."""
    text = subprocess.run(
        ["objdump", "-d", "--no-show-raw-insn", "-C", str(library)], check=True,
        capture_output=True, text=True,
    ).stdout
    funcs: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        m = re.match(r"^[0-9a-f]+ <(.*)>:$", line)
        if m:
            name, i = m.group(1), 2
            while name in funcs:
                name, i = f"{m.group(1)} #{i}", i + 1
            current = funcs.setdefault(name, [])
            continue
        parts = line.split("\t")
        if current is not None and len(parts) >= 2 and parts[1].split():
            op = parts[1].split()[0]
            if _ARITH.match(op):
                current.append(_FMA_FORM.sub(r"\1", op))
    return funcs


def _unsigned(name: str) -> str:
    """``name`` without its parameter list (and its repeat number kept): the key that pairs a
    function with itself after its signature changed."""
    plain, _, repeat = name.replace("(anonymous namespace)::", "").partition(" #")
    return plain.split("(", 1)[0] + (f" #{repeat}" if repeat else "")


def paired(base: dict[str, list[str]], new: dict[str, list[str]]) -> dict[str, list[str]]:
    """``base`` with the functions whose parameter list changed, and nothing else of their name,
    under their new name: a base function and a new one, each the only one of its side with that
    name without parameters, are taken for the same function."""
    base = dict(base)
    gone = collections.defaultdict(list)
    added = collections.defaultdict(list)
    for n in base:
        if n not in new:
            gone[_unsigned(n)].append(n)
    for n in new:
        if n not in base:
            added[_unsigned(n)].append(n)
    for key, olds in gone.items():
        news = added.get(key, [])
        if len(olds) == 1 and len(news) == 1:
            base[news[0]] = base.pop(olds[0])
    return base


def compare(base: dict[str, list[str]], new: dict[str, list[str]]):
    """(names compared, names whose sequence changed, names only in base, names only in new).
    A function whose parameter list changed is compared under its new name."""
    base = paired(base, new)
    shared = [n for n in base if n in new and (base[n] or new[n])]
    changed = [n for n in shared if base[n] != new[n]]
    return shared, changed, [n for n in base if n not in new and base[n]], [
        n for n in new if n not in base and new[n]
    ]


def _short(name: str, width: int = 110) -> str:
    name = name.replace("(anonymous namespace)::", "")
    return name if len(name) <= width else name[: width - 3] + "..."


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="HEAD", help="baseline commit (default HEAD)")
    ap.add_argument("--base-dir", default="/tmp/codegen_base", help="worktree of the baseline")
    ap.add_argument("--allow", nargs="*", default=[],
                    help="functions expected to change (substrings of their names)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from benchmarks.harness import ensure_worktree

    base_dir = ensure_worktree(ROOT, args.base, Path(args.base_dir))
    libs_base, libs_new = build(base_dir), build(ROOT)
    bad = 0
    for name in libs_new:
        b = arithmetic(libs_new[name])
        a = paired(arithmetic(libs_base[name]), b)
        shared, changed, gone, added = compare(a, b)
        print(f"{name}: {len(shared)} functions compared, {len(changed)} with other arithmetic")
        for n in changed:
            allowed = any(s in n for s in args.allow)
            bad += not allowed
            diff = collections.Counter(b[n])
            diff.subtract(collections.Counter(a[n]))
            moved = {k: v for k, v in diff.items() if v}
            print(f"  {'allowed ' if allowed else 'CHANGED '}{_short(n)}: {len(a[n])} -> "
                  f"{len(b[n])} instructions{', counts ' + str(moved) if moved else ', reordered'}")
        for label, names in (("only in the base", gone), ("only here", added)):
            for n in names:
                print(f"  {label}: {_short(n)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
