"""The backward Riccati sweep as a compiled CPU kernel (``riccati.cc``, an XLA FFI handler).

XLA:CPU runs the sweep's ~40 small operations per stage one after the other; the same arithmetic
as one C++ loop takes a fraction of that time (docs/performance.md). :func:`riccati_sweep`
computes what ``ddp.riccati_sweep`` computes (to round-off) and is used by the solver when
``SolverConfig(riccati="native")`` (the default ``"auto"`` picks it on the CPU when it builds).

* Build: on first use, ``$CXX`` (default ``c++``) compiles ``riccati.cc`` against the XLA FFI
  headers that ship with jaxlib, ``-O3 -march=native -ffp-contract=off`` (no FMA the source does
  not write: the same bits on every CPU, docs/development.md), into a cache folder
  (``$QUADJAX_NATIVE_CACHE``, else ``$XDG_CACHE_HOME/quadjax`` or ``~/.cache/quadjax``), keyed by
  the source, the compiler flags, jax's version and the CPU's feature flags; about 10 s once per
  machine. ``QUADJAX_NATIVE=0`` disables it. When no compiler is found the solver falls back to the
  ``jax.numpy`` sweep (``"auto"``) or raises (``"native"``); :func:`unavailable_reason` says why.
* Other kernels: a module that owns compiled kernels (a model's RK4 step, for instance) declares
  its own :class:`NativeLibrary`; this module names no file outside ``quadjax/mpc``.
* ``vmap``: every leading axis is a batch axis of the kernel (``vmap_method="broadcast_all"``); each
  lane takes its own branches (no batch-wide select). Lanes are swept in blocks of 8 (float64; 16
  in float32) laid out lanes innermost (``blocks=True``, the default), bit-identical lane by lane
  to one lane at a time.
* Derivatives: ``jax.custom_jvp`` whose rule differentiates the ``jax.numpy`` sweep, so forward and
  reverse mode, ``vmap`` of them and nested transformations behave exactly as without the kernel.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .riccati import riccati_sweep as reference

__all__ = [
    "NativeLibrary",
    "FP_CONTRACT_FLAGS",
    "build_flags",
    "constants",
    "compiler_version",
    "contract_witness",
    "check_contract",
    "available",
    "unavailable_reason",
    "riccati_sweep",
    "library_path",
    "cache_dir",
]

#: ``-ffp-contract=off``: no multiply and add is fused into an FMA unless the source says so
#: (``std::fma``); with contraction left to the compiler, which products it fused depended on the
#: CPU (``-march=native``), the inlining context and the unrolling, so the bits did too
#: (docs/development.md, "The kernels' floating-point contract"). ``-fno-fast-math`` states the IEEE
#: default that the contract assumes (no reassociation, no reciprocal approximations).
FP_CONTRACT_FLAGS = ("-ffp-contract=off", "-fno-fast-math")
_FLAGS = ("-O3", "-march=native", *FP_CONTRACT_FLAGS, "-std=c++17", "-shared", "-fPIC")
#: GCC only: keep the kernels' short copy and fill loops (a 17-element row of a stage product, a
#: Jacobian's tangent rows) as inline vector moves instead of ``memcpy`` / ``memset`` calls, whose
#: call overhead was ~8 % of a fused iteration. Copies are exact, so no result changes.
_GCC_FLAGS = ("-fno-tree-loop-distribute-patterns",)
#: The header every kernel source may include (``#include "ffi_parallel.h"`` next to it, or
#: ``"mpc/ffi_parallel.h"`` from the package root).
PARALLEL_HEADER = Path(__file__).with_name("ffi_parallel.h")
#: The sweep's templates (``sweep_lane``, ``run_blocks``), for kernels that run the sweep inside a
#: larger computation (``#include "mpc/riccati.h"`` from the package root).
RICCATI_HEADER = Path(__file__).with_name("riccati.h")


def cache_dir() -> Path:
    """Where the compiled kernels are kept."""
    if os.environ.get("QUADJAX_NATIVE_CACHE"):
        return Path(os.environ["QUADJAX_NATIVE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "quadjax"


def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _compiler() -> str:
    return os.environ.get("CXX", "c++")


@functools.cache
def _is_gcc(compiler: str) -> bool:
    try:
        out = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return False
    text = out.stdout.lower()
    return "clang" not in text and ("gcc" in text or "g++" in text or "free software" in text)


def constants() -> tuple[str, ...]:
    """The constants the kernels share with the JAX reference, as ``-D`` definitions, each
    written once on the Python side: the box QP's sufficient decrease and its count of line-search
    steps (``boxqp.ARMIJO``, ``boxqp.LINE_STEPS``, which must be 1, 1/2, ..., then 0, the
    sequence ``riccati.h`` walks)."""
    from . import boxqp

    steps = boxqp.LINE_STEPS
    if steps != tuple(0.5**i for i in range(len(steps) - 1)) + (0.0,):
        raise ValueError("boxqp.LINE_STEPS must be 1, 1/2, ..., 2^-k, then 0 (the kernels' "
                         "sequence)")
    return (f"-DQUADJAX_BOXQP_ARMIJO={boxqp.ARMIJO!r}", f"-DQUADJAX_BOXQP_STEPS={len(steps)}")


def _flags() -> tuple[str, ...]:
    """The compiler's flags: ``_FLAGS``, :func:`constants`, and ``_GCC_FLAGS`` where ``$CXX`` is
    GCC; ``$QUADJAX_NATIVE_MARCH`` replaces ``native`` in ``-march=native`` (a portable build, or
    the tests' second build of the same kernels: under the contract the bits are the same)."""
    march = os.environ.get("QUADJAX_NATIVE_MARCH")
    flags = tuple(f"-march={march}" if march and f == "-march=native" else f for f in _FLAGS)
    return flags + constants() + (_GCC_FLAGS if _is_gcc(_compiler()) else ())


def build_flags() -> tuple[str, ...]:
    """The flags every kernel library is compiled with (``$CXX`` and ``$QUADJAX_NATIVE_MARCH`` read)."""
    return _flags()


@functools.cache
def compiler_version() -> str | None:
    """The first line of ``$CXX --version``, or ``None`` when it does not run."""
    try:
        out = subprocess.run([_compiler(), "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return (out.stdout.splitlines() or [None])[0]


def contract_witness(lib) -> float:
    """``x * y + z`` as the library computes it, for ``x, y, z = 1 + 2^-30, 1 - 2^-30, -1``.

    The exact product is ``1 - 2^-60``: rounded on its own it is 1 and the sum 0, fused into one
    FMA the result is ``-2^-60``. Every library includes the witness (``ffi_parallel.h``)."""
    fn = lib.quadjax_fp_contract_witness
    fn.restype = ctypes.c_double
    fn.argtypes = (ctypes.c_double,) * 3
    return fn(1.0 + 2.0**-30, 1.0 - 2.0**-30, -1.0)


def check_contract(lib, path) -> None:
    """Refuse a library compiled without the floating-point contract (``FP_CONTRACT_FLAGS``)."""
    try:
        value = contract_witness(lib)
    except AttributeError:
        raise RuntimeError(
            f"{path} has no quadjax_fp_contract_witness (its sources do not include ffi_parallel.h)"
        ) from None
    if value != 0.0:
        raise RuntimeError(
            f"{path} fuses multiplies and adds (x * y + z = {value!r}, not 0.0): it was compiled "
            f"without {' '.join(FP_CONTRACT_FLAGS)}, so its bits would depend on the CPU"
        )


@contextlib.contextmanager
def _build_lock(path: Path):
    """Hold ``path``'s build lock (an exclusive ``flock`` on ``path.lock``): of several processes
    that need the same library at once (test workers, Dask workers, a CLI next to a notebook),
    one compiles and the others wait for its file instead of compiling it again. Without
    ``fcntl`` (Windows) no lock: each builds, and the atomic rename keeps the file whole."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as f:
        t0 = time.monotonic()
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            print(f"quadjax: waiting for another process building {path.name}",
                  file=sys.stderr, flush=True)
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            _WAITED.append((path.name, time.monotonic() - t0))
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


#: ``(library file, seconds)`` of each wait for another process's build (for tests)
_WAITED: list = []


class NativeLibrary:
    """A set of C++ XLA FFI handlers built into one shared library on first use, then registered.

    Each module that owns kernels declares its own library (the generic Riccati sweep here, a
    model's RK4 kernels next to that model): ``sources`` (C++ files), ``targets`` (FFI target name
    -> exported handler symbol), ``headers`` (files the sources include: part of the cache key).
    Nothing is compiled on construction; :meth:`unavailable_reason` builds (once per machine: the
    cache file is keyed by the sources, the flags, the compiler, jax's version and the CPU) and
    registers. Call it outside ``jit`` so that no trace waits for a compiler.
    """

    def __init__(self, name: str, sources, targets: dict, headers=()):
        self.name = name
        self.sources = tuple(Path(s) for s in sources)
        self.targets = dict(targets)
        self.headers = tuple(Path(h) for h in headers)
        self._lock = threading.Lock()
        self._state: dict = {}

    def __repr__(self):
        return f"NativeLibrary({self.name!r}, targets={sorted(self.targets)})"

    def library_path(self) -> Path:
        """The cache file of this library for these sources, compiler, jax and CPU."""
        h = hashlib.sha256()
        for part in (
            *(src.read_bytes() for src in (*self.sources, *self.headers)),
            " ".join(_flags()).encode(),
            _compiler().encode(),
            jax.__version__.encode(),
            platform.machine().encode(),
            _cpu_flags().encode(),
        ):
            h.update(part)
            h.update(b"\0")
        return cache_dir() / f"{self.name}-{h.hexdigest()[:16]}.so"

    def _build(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        cmd = [
            _compiler(),
            *_flags(),
            f"-I{jax.ffi.include_dir()}",
            *map(str, self.sources),
            "-o",
            str(tmp),
        ]
        print(
            f"quadjax: compiling the native {self.name} kernels (once per machine, ~10 s)",
            file=sys.stderr,
            flush=True,
        )
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise RuntimeError(f"{' '.join(cmd)} could not run: {e}") from e
        if proc.returncode != 0:
            tmp.unlink(missing_ok=True)
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
        os.replace(tmp, path)  # atomic: concurrent processes see either nothing or the whole file

    def unavailable_reason(self) -> str | None:
        """``None`` when the library is built and registered (building it if needed), else why not."""
        with self._lock:
            if "ok" in self._state:
                return None
            if "error" in self._state:
                return self._state["error"]
            try:
                if os.environ.get("QUADJAX_NATIVE", "1") == "0":
                    raise RuntimeError("disabled by QUADJAX_NATIVE=0")
                path = self.library_path()
                if not path.exists():
                    with _build_lock(path):  # another process may be building it now
                        if not path.exists():
                            self._build(path)
                lib = ctypes.cdll.LoadLibrary(str(path))
                check_contract(lib, path)
                for target, symbol in self.targets.items():
                    jax.ffi.register_ffi_target(
                        target, jax.ffi.pycapsule(getattr(lib, symbol)), platform="cpu"
                    )
                self._state["lib"] = lib
                self._state["ok"] = True
                return None
            except Exception as e:  # no compiler, no headers, a read-only cache: fall back
                self._state["error"] = f"{type(e).__name__}: {e}"
                return self._state["error"]

    def available(self) -> bool:
        """Whether the library can be used here (builds it on the first call)."""
        return self.unavailable_reason() is None

    def require(self, what: str) -> None:
        """Raise ``RuntimeError`` naming ``what`` when the library is unavailable."""
        reason = self.unavailable_reason()
        if reason is not None:
            raise RuntimeError(f"{what} is unavailable: {reason}")


_TARGET = "quadjax_riccati_sweep"
#: The generic backward Riccati sweep (no model knowledge: sizes are read from the operands).
RICCATI = NativeLibrary(
    "riccati",
    [Path(__file__).with_name("riccati.cc")],
    {_TARGET: "QuadjaxRiccatiSweep"},
    headers=[PARALLEL_HEADER, RICCATI_HEADER],
)


def unavailable_reason() -> str | None:
    """``None`` when the Riccati sweep kernel is built and registered, else why not."""
    return RICCATI.unavailable_reason()


def available() -> bool:
    """Whether the Riccati sweep kernel can be used here (builds it on the first call)."""
    return RICCATI.available()


def library_path() -> Path:
    """The cache file of the Riccati sweep kernel."""
    return RICCATI.library_path()


def _call(F, lz, lzz, us, lower, upper, VxN, VxxN, mu, boxqp_iters, blocks=True):
    RICCATI.require("the native Riccati sweep")
    dtype = F.dtype
    N, n, nz = F.shape
    m = nz - n
    args = [jnp.asarray(a, dtype) for a in (F, lz, lzz, us, lower, upper, VxN, VxxN, mu)]
    expected = [(N, n, nz), (N, nz), (N, nz, nz), (N, m), (N, m), (N, m), (n,), (n, n), ()]
    for a, shape in zip(args, expected, strict=True):
        if a.shape != shape:
            raise ValueError(f"riccati_sweep: operand of shape {a.shape}, expected {shape}")
    out = (
        jax.ShapeDtypeStruct((N, m), dtype),
        jax.ShapeDtypeStruct((N, m, n), dtype),
        jax.ShapeDtypeStruct((2,), dtype),
    )
    ks, Ks, dv = jax.ffi.ffi_call(_TARGET, out, vmap_method="broadcast_all")(
        *args, boxqp_iters=np.int64(boxqp_iters), blocks=np.int64(bool(blocks))
    )
    return ks, Ks, dv[0], dv[1]


@functools.partial(jax.custom_jvp, nondiff_argnums=(9, 10, 11))
def _sweep(F, lz, lzz, us, lower, upper, VxN, VxxN, mu, boxqp_iters, batch_branches, blocks):
    return _call(F, lz, lzz, us, lower, upper, VxN, VxxN, mu, boxqp_iters, blocks)


@_sweep.defjvp
def _sweep_jvp(boxqp_iters, batch_branches, blocks, primals, tangents):
    # The primal outputs come from the kernel, not from the reference: under vmap the reference's
    # scan-stacked outputs carry their batch axis second, and jax (0.10) mislabels them when a
    # batched custom_jvp is differentiated inside a cond or scan body (jvp/grad of vmap of a solve).
    _, t_out = jax.jvp(lambda *a: reference(*a, boxqp_iters, batch_branches), primals, tangents)
    return _sweep(*primals, boxqp_iters, batch_branches, blocks), t_out


def riccati_sweep(
    F, lz, lzz, us, lower, upper, VxN, VxxN, mu, boxqp_iters=6, batch_branches=True, blocks=True
):
    """``ddp.riccati_sweep`` (same arguments and results) computed by the C++ kernel.

    ``batch_branches`` only affects the derivative (the ``jax.numpy`` sweep that is differentiated).
    ``blocks`` (static): under ``vmap``, sweep blocks of 8 lanes (float64; 16 in float32) at once,
    laid out lanes innermost so that each value of the stage is one vector register across the
    lanes (n = 13 or 17 states, m = 4 inputs; other sizes and the lanes left over run one at a
    time). Each lane's results are bit-identical to the lane swept alone (``blocks=False``): only
    the speed changes. Raises ``RuntimeError`` when the kernel is unavailable (see
    :func:`unavailable_reason`).
    """
    if not isinstance(blocks, bool):
        raise ValueError(f"riccati_sweep: blocks = {blocks!r} must be True or False")
    return _sweep(F, lz, lzz, us, lower, upper, VxN, VxxN, mu, boxqp_iters, batch_branches, blocks)
