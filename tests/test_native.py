"""The native (C++) backward sweep against the jax.numpy reference, and the structured cost terms."""

import os
import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import ocp
from quadjax.mpc import ddp, native

needs_native = pytest.mark.skipif(
    not native.available(), reason=f"native sweep unavailable: {native.unavailable_reason()}"
)


def test_builds_where_a_compiler_exists():
    if (
        shutil.which(os.environ.get("CXX", "c++")) is None
        or os.environ.get("QUADJAX_NATIVE") == "0"
    ):
        pytest.skip("no C++ compiler here")
    assert native.unavailable_reason() is None


def _instance(key, N, n, m, scale, dtype=jnp.float64, eye_columns=False):
    k = jax.random.split(key, 8)
    A = jnp.eye(n)[None] + 0.05 * jax.random.normal(k[0], (N, n, n))
    if eye_columns:  # the first three columns those of the identity, as a position-free model's
        A = jnp.where(jnp.arange(n) < 3, jnp.eye(n)[None], A)
    F = jnp.concatenate([A, 0.1 * jax.random.normal(k[1], (N, n, m))], axis=2)
    R = jax.random.normal(k[2], (N, n + m, n + m))
    lzz = jnp.einsum("kij,kil->kjl", R, R) + 0.1 * jnp.eye(n + m)[None]
    lz = scale * jax.random.normal(k[3], (N, n + m))
    us = jax.random.uniform(k[4], (N, m))
    lo, hi = jnp.zeros((N, m)), jnp.ones((N, m))
    VxN = jax.random.normal(k[5], (n,))
    B = jax.random.normal(k[6], (n, n))
    args = (F, lz, lzz, us, lo, hi, VxN, B @ B.T, jnp.asarray(1e-3))
    return tuple(jnp.asarray(a, dtype) for a in args)


def _active(args, ks):
    us, lo, hi = args[3], args[4], args[5]
    return int(jnp.sum((us + ks <= lo + 1e-9) | (us + ks >= hi - 1e-9)))


@needs_native
# the quadrotor's shape in the default tier; the other two shapes' compiles in the slow tier
@pytest.mark.parametrize("n, m", [(13, 4), pytest.param(3, 2, marks=pytest.mark.slow),
                                  pytest.param(5, 1, marks=pytest.mark.slow)])
@pytest.mark.parametrize("scale", [0.01, 1.0, 30.0])
def test_equals_reference(n, m, scale):
    """The compiled specialisation (13, 4) and the generic sizes, with none / some / most bounds
    active, agree with the jax.numpy sweep to round-off."""
    args = _instance(jax.random.PRNGKey(n + m), 25, n, m, scale)
    ref = ddp.riccati_sweep(*args)
    out = native.riccati_sweep(*args)
    if scale >= 1.0:
        assert _active(args, ref[0]) > 0  # the projected-Newton path is exercised
    for a, b in zip(out, ref, strict=True):
        chex.assert_trees_all_close(a, b, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(b))))


@needs_native
@pytest.mark.slow
def test_vmap_is_lanewise_and_float32():
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    batch = jax.vmap(lambda k: _instance(k, 10, 13, 4, 3.0))(keys)
    out = jax.jit(jax.vmap(native.riccati_sweep))(*batch)
    one = jax.jit(ddp.riccati_sweep)
    for i in range(4):
        ref = one(*[a[i] for a in batch])
        for a, b in zip(out, ref, strict=True):
            chex.assert_trees_all_close(a[i], b, rtol=1e-11, atol=1e-9)
    # unbatched operands (the box) broadcast; nested vmap flattens to one batch axis
    F2 = jnp.stack([batch[0], batch[0]])
    nested = jax.vmap(
        jax.vmap(lambda F: native.riccati_sweep(F, *jax.tree.map(lambda a: a[0], batch[1:])))
    )(F2)
    chex.assert_shape(nested[1], (2, 4, 10, 4, 13))
    # float32: the kernel's float instantiation against the float64 reference
    args32 = _instance(jax.random.PRNGKey(5), 10, 13, 4, 0.01, jnp.float32)
    out32 = native.riccati_sweep(*args32)
    assert out32[0].dtype == jnp.float32
    ref64 = ddp.riccati_sweep(*(a.astype(jnp.float64) for a in args32))
    chex.assert_trees_all_close(out32[1], ref64[1], rtol=2e-3, atol=2e-3)


@pytest.mark.slow
@needs_native
def test_derivatives_are_the_reference_derivatives():
    """Forward mode equals the reference's; the reverse-mode gradient of a scalar of the result
    matches that directional derivative (``<grad, t> == jvp``)."""
    args = _instance(jax.random.PRNGKey(7), 6, 13, 4, 3.0)
    tangents = tuple(jax.random.normal(jax.random.PRNGKey(i), a.shape) for i, a in enumerate(args))
    # two projected-Newton iterations keep the compile short; the kernel runs the same number
    nat = lambda *a: native.riccati_sweep(*a, 2)
    ref = lambda *a: ddp.riccati_sweep(*a, 2)
    loss = lambda sweep: lambda *a: jnp.sum(sweep(*a)[1] ** 2) + sweep(*a)[3]

    @jax.jit
    def both(args, tangents):
        _, t_nat = jax.jvp(nat, args, tangents)
        _, t_ref = jax.jvp(ref, args, tangents)
        _, d_ref = jax.jvp(loss(ref), args, tangents)
        g = jax.grad(loss(nat), argnums=tuple(range(9)))(*args)
        return (
            t_nat,
            t_ref,
            d_ref,
            sum(jnp.sum(gi * ti) for gi, ti in zip(g, tangents, strict=True)),
        )

    t_nat, t_ref, d_ref, d_nat = both(args, tangents)
    chex.assert_trees_all_close(t_nat, t_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(d_nat, d_ref, rtol=1e-9)


@needs_native
def test_bad_operands():
    args = list(_instance(jax.random.PRNGKey(0), 5, 13, 4, 1.0))
    args[3] = args[3][:, :3]
    with pytest.raises(ValueError, match="riccati_sweep"):
        native.riccati_sweep(*args)
    with pytest.raises(ValueError, match="riccati"):
        qj.SolverConfig(riccati="native", linearize="sweep")
    with pytest.raises(ValueError, match="riccati"):
        qj.SolverConfig(riccati="fortran")


def test_structured_cost_terms_equal_the_generic_gauss_newton():
    """The OCP's ``cost_derivatives`` hook against ``R' W r, R' W R`` of ``jax.jacfwd``."""
    k = jax.random.split(jax.random.PRNGKey(11), 6)
    unit = lambda v: v / jnp.linalg.norm(v)
    x = jax.random.normal(k[0], (13,)).at[3:7].apply(unit)
    xr = jax.random.normal(k[1], (13,)).at[3:7].apply(unit)
    u = jax.random.normal(k[2], (4,))
    arg = (
        xr,
        jnp.abs(jax.random.normal(k[3], (13,))),
        jnp.abs(jax.random.normal(k[4], (4,))),
        jax.random.normal(k[5], (4,)),
    )
    lz, lzz = ocp._stage_cost_derivatives(x, u, arg)
    z = jnp.concatenate([x, u])
    R = jax.jacfwd(lambda z: ocp._stage_residual(z[:13], z[13:], arg)[0])(z)
    r, w = ocp._stage_residual(x, u, arg)
    chex.assert_trees_all_close(lz, R.T @ (w * r), atol=1e-14)
    chex.assert_trees_all_close(lzz, R.T @ (w[:, None] * R), atol=1e-14)


@needs_native
def test_solver_native_equals_jax():
    """Whole converged solves from the far start with ``t_min = 0`` (bounds active at the optimum)."""
    params = qj.crazyflie(t_min=0.0)
    x0 = qj.hover_state((2.0, 0.0, 5.0))
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.3)), (31, 1))
    q = jnp.asarray([7.0, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7])
    w = qj.CostWeights(q, jnp.ones(4), q, jnp.full(4, float(qj.hover_thrust(params))))
    sols = {
        ric: qj.solve_ocp(x0, xref, w, params, 0.01, qj.SolverConfig(horizon=30, riccati=ric))
        for ric in ("native", "jax")
    }
    assert sols["native"].result == qj.RESULTS.successful
    assert np.sum(np.asarray(sols["jax"].u) <= 1e-12) >= 4
    np.testing.assert_allclose(sols["native"].cost, sols["jax"].cost, rtol=1e-10)
    np.testing.assert_allclose(sols["native"].u, sols["jax"].u, atol=1e-7)


def _bits_equal(a, b):
    """Bit-identical arrays (NaN where NaN)."""
    return all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


@needs_native
@pytest.mark.parametrize("dtype,n", [
    pytest.param(jnp.float64, 13, marks=pytest.mark.slow),  # each its own cold compile; the
    pytest.param(jnp.float32, 13, marks=pytest.mark.slow),  # landing solves' blocks stay below
    pytest.param(jnp.float64, 17, marks=pytest.mark.slow),
    pytest.param(jnp.float32, 17, marks=pytest.mark.slow),
])
def test_lane_blocks_are_bit_identical_to_one_lane_at_a_time(dtype, n):
    """The lanes-innermost block kernel against the per-lane kernel, lane by lane and bit for bit:
    19 lanes (whole blocks and lanes left over), bounds inactive, some and most active, and a
    lane with an indefinite stage Hessian (the projected-Newton path with a failed factorisation).
    Every other lane's F has the identity's first three columns, which the per-lane kernel's
    products skip (the block kernel's are dense)."""
    sweep = lambda blocks: jax.jit(
        jax.vmap(lambda *a: native.riccati_sweep(*a, blocks=blocks))
    )
    keys = jax.random.split(jax.random.PRNGKey(n), 19)
    for scale in (0.01, 1.0, 30.0):
        batch = [jnp.stack(parts) for parts in zip(*(
            _instance(k, 20, n, 4, scale, dtype, eye_columns=i % 2 == 0)
            for i, k in enumerate(keys)), strict=True)]
        if scale == 30.0:  # one lane with an indefinite l_uu at one stage: a non-positive pivot
            batch = list(batch)
            batch[2] = batch[2].at[5, 7, n:, n:].set(-jnp.eye(4, dtype=dtype))
        ref, out = sweep(False)(*batch), sweep(True)(*batch)
        if scale >= 1.0:
            assert _active(tuple(a[0] for a in batch), ref[0][0]) > 0
        assert _bits_equal(out, ref), (dtype, n, scale)


@needs_native
def test_lane_blocks_are_bit_identical_in_landing_solves():
    """Batched real-time iterations of the landing OCP from 11 perturbed starts, with a thrust
    box that binds (t_max below the first step's demand): every output bit-identical with
    ``riccati_blocks`` on and off."""
    params = qj.crazyflie(t_max=0.12)
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.3)), (41, 1))
    q = jnp.asarray([7.0, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7])
    w = qj.CostWeights(q, jnp.ones(4), q, jnp.full(4, float(qj.hover_thrust(params))))
    x0s = jax.vmap(qj.hover_state)(
        jnp.asarray([[2.0, 0.0, 5.0]]) + jax.random.normal(jax.random.PRNGKey(1), (11, 3))
    )

    def solve(blocks):
        cfg = qj.SolverConfig(horizon=40, mode="rti", rti_iters=3, riccati_blocks=blocks)
        return jax.jit(jax.vmap(lambda x0: qj.solve_ocp(x0, xref, w, params, 0.01, cfg).u))(x0s)

    ref = solve(False)
    assert np.sum(np.asarray(ref) >= 0.12 - 1e-12) > 0  # bounds active
    assert _bits_equal(solve(True), ref)
    with pytest.raises(TypeError, match="riccati_blocks"):
        qj.SolverConfig(riccati_blocks=1)


def _libraries():
    """Every kernel library of the package: the sweep, the stock model's, a generated model's."""
    from quadjax import generated_model, native_model

    libs = [native.RICCATI, native_model.LIBRARY]
    params = qj.crazyflie(motor_time_constant=0.05)
    gen = generated_model._ready(qj.MotorLagModel(), params, jnp.asarray(0.01), jnp.float64)
    return [*libs, gen.library()]


@needs_native
def test_every_library_keeps_the_floating_point_contract():
    """The kernels are compiled with no implicit FMA: each library's witness ``x * y + z`` is
    rounded twice (0.0), not once (-2^-60), so their bits do not depend on the CPU."""
    import ctypes

    for lib in _libraries():
        assert lib.available(), lib
        assert native.FP_CONTRACT_FLAGS[0] in " ".join(native._flags())
        assert native.contract_witness(ctypes.cdll.LoadLibrary(str(lib.library_path()))) == 0.0


@needs_native
def test_a_library_compiled_with_contraction_is_refused(tmp_path):
    """The witness can fail: built with ``-ffp-contract=fast`` on an FMA target (x86-64-v3, or any
    aarch64), the same source fuses, and the check refuses the library, naming the flags."""
    import ctypes
    import platform
    import subprocess

    x86 = platform.machine() in ("x86_64", "AMD64")
    if x86 and "fma" not in native._cpu_flags().split():
        pytest.skip("this x86-64 CPU has no FMA to fuse with")
    src = tmp_path / "w.cc"
    src.write_text('#include "mpc/ffi_parallel.h"\n')
    target = ["-march=x86-64-v3"] if x86 else []
    so = tmp_path / "w.so"
    cmd = [native._compiler(), "-O2", *target, "-ffp-contract=fast", "-std=c++17", "-shared",
           "-fPIC", f"-I{jax.ffi.include_dir()}", f"-I{native.PARALLEL_HEADER.parents[1]}",
           str(src), "-o", str(so)]
    subprocess.run(cmd, check=True, capture_output=True)
    lib = ctypes.cdll.LoadLibrary(str(so))  # loading runs nothing: the witness is a plain function
    assert native.contract_witness(lib) == -(2.0**-60)
    with pytest.raises(RuntimeError, match="ffp-contract=off"):
        native.check_contract(lib, so)


def test_a_library_another_process_is_building_is_waited_for_not_compiled_again(tmp_path,
                                                                                monkeypatch):
    """Two users of one library at once (test workers, sweep workers; here two threads, each with
    its own open file, which ``flock`` keeps apart as it does processes): the second waits on
    the first's build lock, finds its file and compiles nothing; the compiler ran once."""
    import threading
    import time

    monkeypatch.setenv("QUADJAX_NATIVE_CACHE", str(tmp_path))
    builds = []

    def fake_build(self, path):
        builds.append(path.name)
        time.sleep(0.5)  # the compiler at work while the other thread arrives
        path.write_bytes(b"not a library")

    monkeypatch.setattr(native.NativeLibrary, "_build", fake_build)
    src = tmp_path / "k.cc"
    src.write_text("// a kernel\n")
    libs = [native.NativeLibrary("probe", [src], {}) for _ in range(2)]  # two processes' own
    waited = len(native._WAITED)
    reasons = [None, None]

    def use(i):
        time.sleep(0.1 * i)
        reasons[i] = libs[i].unavailable_reason()

    threads = [threading.Thread(target=use, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert builds == [libs[0].library_path().name]
    assert [name for name, _ in native._WAITED[waited:]] == builds
    # both then tried to load the same (fake) file: the one error, not a second build
    assert all(r is not None and r.startswith("OSError") for r in reasons), reasons


def _other_build(tmp_path, solves):
    """This build's outputs of ``tests/_cross_build.py`` and those of the kernels built for the
    instruction-set baseline (x86-64: SSE2, no AVX, no FMA; aarch64: armv8-a) in a second
    process."""
    import platform
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).parent
    sys.path.insert(0, str(here))
    try:
        import _cross_build
    finally:
        sys.path.remove(str(here))
    mine = _cross_build.outputs(solves)
    march = "x86-64" if platform.machine() in ("x86_64", "AMD64") else "armv8-a"
    env = dict(os.environ, QUADJAX_NATIVE_MARCH=march, QUADJAX_NATIVE_CACHE=str(tmp_path / "so"))
    cmd = [sys.executable, str(here / "_cross_build.py"), str(tmp_path / "o.npz")]
    proc = subprocess.run(cmd + ([] if solves else ["--sweep"]), env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert list((tmp_path / "so").glob("*.so")), "the second build compiled nothing"
    return mine, dict(np.load(tmp_path / "o.npz"))


def _assert_bits(mine, other):
    assert set(other) == set(mine)
    for k, v in mine.items():
        assert other[k].dtype == v.dtype and other[k].tobytes() == v.tobytes(), k


@needs_native
@pytest.mark.slow  # ~50 s: a second build of the sweep kernel for the baseline ISA
def test_kernels_built_for_another_cpu_give_the_same_bits(tmp_path):
    """The contract's promise across instruction sets: the sweep kernel built for the baseline
    (no AVX, no FMA) in a second process gives this build's (``-march=native``) bits, blocks and
    lanes, float64 and float32."""
    _assert_bits(*_other_build(tmp_path, solves=False))


@needs_native
@pytest.mark.slow
def test_solves_with_kernels_built_for_another_cpu_give_the_same_bits(tmp_path):
    """The same for whole solves (every library: the sweep, the stock model's Jacobians and
    rollouts, the fused iteration): a converged landing solve and a vmapped RTI whose thrust box
    binds."""
    _assert_bits(*_other_build(tmp_path, solves=True))
