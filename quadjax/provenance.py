"""Where a result came from: versions, commit, machine, kernel path, precision and command line.

``quadjax reproduce`` stores ``provenance()`` under the key ``"provenance"`` of ``metrics.json``
and ``claims.json``, because a verdict decided by round-off (the rotor-fault claim, docs/results.md)
is only comparable between runs on the same arithmetic.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys

from .version import __version__

__all__ = ["provenance"]


def _git_commit(path: str) -> str | None:
    """``git rev-parse HEAD`` of the checkout holding ``path`` (``+dirty`` if it has changes), or
    ``None`` outside a git checkout or without git."""
    try:
        run = dict(cwd=path, capture_output=True, text=True, timeout=10, check=True)
        commit = subprocess.run(["git", "rev-parse", "HEAD"], **run).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], **run).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "") if commit else None


def _cpu() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else ``platform.processor()``."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _kernels() -> dict:
    """Which path the default solver (``riccati="auto"``, ``integrator="auto"``) takes: ``"native"``
    when both compiled kernels load, else ``"jax"`` with the reason."""
    from . import native_model
    from .mpc import native

    reasons = [
        r for r in (native.unavailable_reason(), native_model.LIBRARY.unavailable_reason()) if r
    ]
    return dict(kernels="jax" if reasons else "native", kernels_unavailable=reasons or None)


#: the CPU features that decide which instructions the kernels and XLA may use
_ISA = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512vl", "asimd", "sve")


def _isa() -> list:
    """The CPU's vector features among ``_ISA`` (``/proc/cpuinfo``'s flags)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    have = set(line.split(":", 1)[1].split())
                    return [x for x in _ISA if x in have]
    except OSError:
        pass
    return []


def _build() -> dict:
    """How the kernels are compiled: the compiler's first ``--version`` line and its flags."""
    from .mpc import native

    compiler = native.compiler_version()
    return dict(native_compiler=compiler, native_flags=" ".join(native.build_flags()))


def provenance(argv=None) -> dict:
    """Plain-data record of what produced a result: quadjax version, git commit of the package's
    checkout (``None`` for an installed copy), jax / jaxlib versions, Python, platform, CPU, JAX
    backend and devices, the CPU's vector features, the solver's kernel path (``"native"`` or
    ``"jax"``) with the compiler and flags that build it (the contract of docs/development.md), the default float
    dtype and the command line (``sys.argv`` unless ``argv`` is given). Never raises for a missing
    git or ``/proc``; loading the kernels may build them (as the first solve would).
    """
    import jax
    import jaxlib


    return dict(
        quadjax_version=__version__,
        git_commit=_git_commit(os.path.dirname(os.path.abspath(__file__))),
        jax_version=jax.__version__,
        jaxlib_version=jaxlib.__version__,
        python_version=platform.python_version(),
        platform=platform.platform(),
        cpu=_cpu(),
        cpu_count=os.cpu_count(),
        backend=jax.default_backend(),
        devices=[str(d) for d in jax.devices()],
        cpu_isa=_isa(),
        **_kernels(),
        **_build(),
        dtype="float64" if jax.config.jax_enable_x64 else "float32",
        argv=list(sys.argv if argv is None else argv),
    )
