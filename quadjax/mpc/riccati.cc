// Native backward sweep of the box-constrained Gauss-Newton DDP (quadjax/mpc/ddp.py), as an XLA FFI
// handler for the CPU.
//
// The same computation as ddp._riccati_sweep (the reference, in jax.numpy): for k = N-1 .. 0,
//
//   Q_z  = l_z + F' V_x,   Q_zz = l_zz + F' V_xx F,   F = [A B] (n x n+m),
//   (k, K) = the stage box QP  min 1/2 d'(Q_uu + mu I) d + Q_u' d,  lo - u <= d <= hi - u,
//            by projected Newton from d = 0 (Bertsekas 1982; box-DDP), K on its free set,
//   V_x  = Q_x + K'(Q_uu k + Q_u) + Q_ux' k,   V_xx = Q_xx + sym(K'(Q_uu K + 2 Q_ux)),
//
// accumulating dv1 = sum k'Q_u and dv2 = sum 1/2 k'Q_uu k. Every leading axis of the operands is a
// batch axis (jax.vmap with vmap_method="broadcast_all"); lanes are independent and each one takes its
// own branches (no batch-wide select); with the attribute blocks = 1 the specialised sizes sweep
// blocks of lanes at once, lanes innermost (sweep_block, bit-identical per lane). Sizes are read
// from the shapes; two common sizes, (n, m) = (13, 4) and (17, 4), have compile-time
// specialisations (a speed-up, not a restriction). Derivatives are not computed here: the Python
// wrapper differentiates the jax.numpy reference instead.

#include <string>

#include "riccati.h"

namespace {

// blocks = 0: one lane at a time (sweep_lane); 1: blocks of 64 bytes' worth of lanes (8 in float64,
// 16 in float32: one vector register per value) by sweep_block, for the specialised sizes.
template <typename T>
ffi::Error run(ffi::ThreadPool& pool, int64_t B, int N, int n, int m, ffi::AnyBuffer F,
               ffi::AnyBuffer lz, ffi::AnyBuffer lzz, ffi::AnyBuffer u, ffi::AnyBuffer lo,
               ffi::AnyBuffer hi, ffi::AnyBuffer VxN, ffi::AnyBuffer VxxN, ffi::AnyBuffer mu,
               ffi::AnyBuffer ks, ffi::AnyBuffer Ks, ffi::AnyBuffer dv, int iters, bool blocks) {
  const int nz = n + m;
  const T* pF = static_cast<const T*>(F.untyped_data());
  const T* plz = static_cast<const T*>(lz.untyped_data());
  const T* plzz = static_cast<const T*>(lzz.untyped_data());
  const T* pu = static_cast<const T*>(u.untyped_data());
  const T* plo = static_cast<const T*>(lo.untyped_data());
  const T* phi = static_cast<const T*>(hi.untyped_data());
  const T* pV = static_cast<const T*>(VxN.untyped_data());
  const T* pVV = static_cast<const T*>(VxxN.untyped_data());
  const T* pmu = static_cast<const T*>(mu.untyped_data());
  T* pks = static_cast<T*>(ks.untyped_data());
  T* pKs = static_cast<T*>(Ks.untyped_data());
  T* pdv = static_cast<T*>(dv.untyped_data());
  constexpr int L = 64 / sizeof(T);
  if (blocks && B > 1 && m == 4) {
    if (n == 13) {
      run_blocks<T, 13, 4, L>(pool, B, N, pF, plz, plzz, pu, plo, phi, pV, pVV, pmu, pks, pKs, pdv,
                              iters);
      return ffi::Error::Success();
    }
    if (n == 17) {
      run_blocks<T, 17, 4, L>(pool, B, N, pF, plz, plzz, pu, plo, phi, pV, pVV, pmu, pks, pKs, pdv,
                              iters);
      return ffi::Error::Success();
    }
  }
  // lanes in parallel (one lane's sweep is ~100 us: worth a task from two lanes on)
  quadjax::parallel_for(pool, B, 1, [=](int64_t start, int64_t stop) {
    Work<T> w(n, m);
    for (int64_t b = start; b < stop; ++b) {
      const T* a[] = {pF + b * N * n * nz, plz + b * N * nz, plzz + b * N * nz * nz,
                      pu + b * N * m,      plo + b * N * m,  phi + b * N * m,
                      pV + b * n,          pVV + b * n * n};
      T* o[] = {pks + b * N * m, pKs + b * N * m * n, pdv + b * 2};
      // sizes known at compile time unroll the small products; any other size runs the same
      // code with run-time sizes (rigid-body states with and without rotor states, 4 inputs)
      if (n == 13 && m == 4)
        sweep_lane<T, 13, 4>(N, n, m, a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], pmu[b],
                             iters, o[0], o[1], o[2], w);
      else if (n == 17 && m == 4)
        sweep_lane<T, 17, 4>(N, n, m, a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], pmu[b],
                             iters, o[0], o[1], o[2], w);
      else
        sweep_lane<T, 0, 0>(N, n, m, a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], pmu[b],
                            iters, o[0], o[1], o[2], w);
    }
  });
  return ffi::Error::Success();
}

ffi::Error RiccatiSweepImpl(ffi::AnyBuffer F, ffi::AnyBuffer lz, ffi::AnyBuffer lzz,
                            ffi::AnyBuffer u, ffi::AnyBuffer lo, ffi::AnyBuffer hi,
                            ffi::AnyBuffer VxN, ffi::AnyBuffer VxxN, ffi::AnyBuffer mu,
                            ffi::Result<ffi::AnyBuffer> ks, ffi::Result<ffi::AnyBuffer> Ks,
                            ffi::Result<ffi::AnyBuffer> dv, int64_t boxqp_iters, int64_t blocks,
                            ffi::ThreadPool pool) {
  const auto d = F.dimensions();
  const int r = static_cast<int>(d.size());
  if (r < 3) return ffi::Error::InvalidArgument("riccati_sweep: F must be (..., N, n, n + m)");
  int64_t B = 1;
  for (int i = 0; i < r - 3; ++i) B *= d[i];
  const int N = static_cast<int>(d[r - 3]), n = static_cast<int>(d[r - 2]);
  const int m = static_cast<int>(d[r - 1]) - n;
  if (m < 1 || n < 1) return ffi::Error::InvalidArgument("riccati_sweep: need n, m >= 1");
  const int64_t nz = n + m;
  const struct {
    const ffi::AnyBuffer* b;
    int64_t count;
    const char* name;
  } checks[] = {{&lz, B * N * nz, "l_z"},   {&lzz, B * N * nz * nz, "l_zz"}, {&u, B * N * m, "u"},
                {&lo, B * N * m, "lower"},  {&hi, B * N * m, "upper"},       {&VxN, B * n, "V_x"},
                {&VxxN, B * n * n, "V_xx"}, {&mu, B, "mu"}};
  for (const auto& c : checks) {
    if (static_cast<int64_t>(c.b->element_count()) != c.count)
      return ffi::Error::InvalidArgument(std::string("riccati_sweep: bad size of ") + c.name);
    if (c.b->element_type() != F.element_type())
      return ffi::Error::InvalidArgument(std::string("riccati_sweep: dtype of ") + c.name);
  }
  const int iters = static_cast<int>(boxqp_iters);
  if (blocks != 0 && blocks != 1)
    return ffi::Error::InvalidArgument("riccati_sweep: blocks must be 0 or 1");
  switch (F.element_type()) {
    case ffi::DataType::F64:
      return run<double>(pool, B, N, n, m, F, lz, lzz, u, lo, hi, VxN, VxxN, mu, *ks, *Ks, *dv, iters,
                          blocks != 0);
    case ffi::DataType::F32:
      return run<float>(pool, B, N, n, m, F, lz, lzz, u, lo, hi, VxN, VxxN, mu, *ks, *Ks, *dv, iters,
                          blocks != 0);
    default:
      return ffi::Error::InvalidArgument("riccati_sweep: float32 or float64 only");
  }
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxRiccatiSweep, RiccatiSweepImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()  // F
                                  .Arg<ffi::AnyBuffer>()  // l_z
                                  .Arg<ffi::AnyBuffer>()  // l_zz
                                  .Arg<ffi::AnyBuffer>()  // u
                                  .Arg<ffi::AnyBuffer>()  // lower
                                  .Arg<ffi::AnyBuffer>()  // upper
                                  .Arg<ffi::AnyBuffer>()  // V_x(N)
                                  .Arg<ffi::AnyBuffer>()  // V_xx(N)
                                  .Arg<ffi::AnyBuffer>()  // mu
                                  .Ret<ffi::AnyBuffer>()  // k
                                  .Ret<ffi::AnyBuffer>()  // K
                                  .Ret<ffi::AnyBuffer>()  // (dv1, dv2)
                                  .Attr<int64_t>("boxqp_iters")
                                  .Attr<int64_t>("blocks")
                                  .Ctx<ffi::ThreadPool>());
