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
// own branches (no batch-wide select). Sizes are read from the shapes; two common sizes, (n, m) =
// (13, 4) and (17, 4), have compile-time specialisations (a speed-up, not a restriction). Derivatives are not computed here: the Python
// wrapper differentiates the jax.numpy reference instead.

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "ffi_parallel.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr double kArmijo = 0.1;  // boxqp._ARMIJO
constexpr int kSteps = 32;       // boxqp._STEPS: 1, 1/2, ..., 2^-30, then 0

// Cholesky factor L (lower, row-major m x m) of SPD H; NaN on a non-positive pivot (as jnp.sqrt).
template <typename T>
inline void cholesky(const T* H, T* L, int m) {
  for (int j = 0; j < m; ++j) {
    T s = H[j * m + j];
    for (int k = 0; k < j; ++k) s -= L[j * m + k] * L[j * m + k];
    L[j * m + j] = std::sqrt(s);
    for (int i = j + 1; i < m; ++i) {
      T t = H[i * m + j];
      for (int k = 0; k < j; ++k) t -= L[i * m + k] * L[j * m + k];
      L[i * m + j] = t / L[j * m + j];
    }
    for (int i = 0; i < j; ++i) L[i * m + j] = T(0);
  }
}

// Solve L L' X = B in place, B row-major m x c.
template <typename T>
inline void chol_solve(const T* L, T* B, int m, int c) {
  for (int i = 0; i < m; ++i) {
    for (int k = 0; k < i; ++k) {
      const T l = L[i * m + k];
      for (int j = 0; j < c; ++j) B[i * c + j] -= l * B[k * c + j];
    }
    const T d = T(1) / L[i * m + i];
    for (int j = 0; j < c; ++j) B[i * c + j] *= d;
  }
  for (int i = m - 1; i >= 0; --i) {
    for (int k = i + 1; k < m; ++k) {
      const T l = L[k * m + i];
      for (int j = 0; j < c; ++j) B[i * c + j] -= l * B[k * c + j];
    }
    const T d = T(1) / L[i * m + i];
    for (int j = 0; j < c; ++j) B[i * c + j] *= d;
  }
}

// H restricted to the free set, identity on the clamped rows and columns (boxqp.masked_hessian).
template <typename T>
inline void masked(const T* H, const char* free_, T* Hf, int m) {
  for (int i = 0; i < m; ++i)
    for (int j = 0; j < m; ++j)
      Hf[i * m + j] = (free_[i] && free_[j]) ? H[i * m + j] : T(i == j ? 1 : 0);
}

template <typename T>
inline T qp_value(const T* H, const T* g, const T* x, int m) {  // 1/2 x'Hx + g'x
  T v = T(0);
  for (int i = 0; i < m; ++i) {
    T hx = T(0);
    for (int j = 0; j < m; ++j) hx += H[i * m + j] * x[j];
    v += x[i] * (T(0.5) * hx + g[i]);
  }
  return v;
}

// Gradient g + Hx and the clamped set at x.
template <typename T>
inline void clamped_set(const T* H, const T* g, const T* lo, const T* hi, const T* x, T* grad,
                        char* clamped, int m) {
  for (int i = 0; i < m; ++i) {
    T s = g[i];
    for (int j = 0; j < m; ++j) s += H[i * m + j] * x[j];
    grad[i] = s;
    clamped[i] = (x[i] <= lo[i] && s > T(0)) || (x[i] >= hi[i] && s < T(0));
  }
}

inline double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }
inline float clip(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

// Scratch of one lane, sized once per call.
template <typename T>
struct Work {
  std::vector<T> S, Vx, Vxx, Qz, VF, Qzz, Quu, H, L, sol, Hf, x, dx, cand, grad, gradn, Quuk, M, rhs;
  std::vector<T> dlo, dhi, kk, Qu;
  std::vector<char> free_, clamped, clamped_next, clamped0;
  Work(int n, int m) {
    const int nz = n + m;
    S.resize(n * n), Vx.resize(n), Vxx.resize(n * n), Qz.resize(nz), VF.resize(n * nz), Qzz.resize(nz * nz);
    Quu.resize(m * m), H.resize(m * m), L.resize(m * m), sol.resize(m * (1 + n)), Hf.resize(m * m);
    x.resize(m), dx.resize(m), cand.resize(m), grad.resize(m), gradn.resize(m), Quuk.resize(m);
    M.resize(m * n), rhs.resize(m * n);
    dlo.resize(m), dhi.resize(m), kk.resize(m), Qu.resize(m);
    free_.resize(m), clamped.resize(m), clamped_next.resize(m), clamped0.resize(m);
  }
};

// Projected Newton for min 1/2 x'Hx + g'x, lo <= x <= hi, from x = clip(0) (boxqp.box_qp).
template <typename T>
inline void box_qp(const T* H, const T* g, const T* lo, const T* hi, int iters, int m, Work<T>& w,
                   T* x, char* free_) {
  char* clamped = w.clamped.data();
  char* clamped_next = w.clamped_next.data();
  T* grad = w.grad.data();
  T* dx = w.dx.data();
  T* cand = w.cand.data();
  T* Hf = w.Hf.data();
  T* L = w.L.data();
  for (int i = 0; i < m; ++i) x[i] = clip(T(0), lo[i], hi[i]);
  bool settled = false;
  for (int it = 0; it < iters && !settled; ++it) {
    clamped_set(H, g, lo, hi, x, grad, clamped, m);
    for (int i = 0; i < m; ++i) free_[i] = !clamped[i];
    masked(H, free_, Hf, m);
    for (int i = 0; i < m; ++i) dx[i] = free_[i] ? grad[i] : T(0);
    cholesky(Hf, L, m);
    chol_solve(L, dx, m, 1);
    for (int i = 0; i < m; ++i) dx[i] = -dx[i];
    const T f0 = qp_value(H, g, x, m);
    int idx = -1;
    T s = T(1);
    for (int si = 0; si < kSteps; ++si, s *= T(0.5)) {
      const T step = si == kSteps - 1 ? T(0) : s;
      T lin = T(0);
      for (int i = 0; i < m; ++i) {
        cand[i] = clip(x[i] + step * dx[i], lo[i], hi[i]);
        lin += (cand[i] - x[i]) * grad[i];
      }
      if (qp_value(H, g, cand, m) - f0 <= T(kArmijo) * lin) {
        idx = si;
        break;
      }
    }
    if (idx != 0) {
      // non-finite: no candidate passed; argmax of all-false is the first (full) step
      if (idx < 0)
        for (int i = 0; i < m; ++i) cand[i] = clip(x[i] + dx[i], lo[i], hi[i]);
    }
    bool full = idx <= 0;
    for (int i = 0; i < m; ++i) full = full && (x[i] + dx[i] == cand[i]);
    clamped_set(H, g, lo, hi, cand, w.gradn.data(), clamped_next, m);
    bool same = true;
    for (int i = 0; i < m; ++i) same = same && (clamped_next[i] == clamped[i]);
    settled = (idx <= 0) && full && same;
    for (int i = 0; i < m; ++i) x[i] = cand[i];
  }
  clamped_set(H, g, lo, hi, x, grad, clamped, m);
  for (int i = 0; i < m; ++i) free_[i] = !clamped[i];
}

// One lane's sweep. NS, MS > 0 fix n and m at compile time (then equal to n, m).
template <typename T, int NS, int MS>
void sweep_lane(int N, int n_, int m_, const T* F, const T* lz, const T* lzz, const T* u,
                const T* lo, const T* hi, const T* VxN, const T* VxxN, T mu, int iters, T* ks,
                T* Ks, T* dv, Work<T>& w) {
  const int n = NS > 0 ? NS : n_;
  const int m = MS > 0 ? MS : m_;
  const int nz = n + m;
  T* __restrict Vx = w.Vx.data();
  T* __restrict Vxx = w.Vxx.data();
  T* __restrict Qz = w.Qz.data();
  T* __restrict VF = w.VF.data();
  T* __restrict Qzz = w.Qzz.data();
  T* __restrict Quu = w.Quu.data();
  T* __restrict H = w.H.data();
  T* __restrict L = w.L.data();
  T* __restrict sol = w.sol.data();
  T* __restrict Quuk = w.Quuk.data();
  T* __restrict M = w.M.data();
  for (int i = 0; i < n; ++i) Vx[i] = VxN[i];
  for (int i = 0; i < n * n; ++i) Vxx[i] = VxxN[i];
  T dv1 = T(0), dv2 = T(0);
  T* __restrict dlo = w.dlo.data();
  T* __restrict dhi = w.dhi.data();
  T* __restrict kk = w.kk.data();
  T* __restrict Qu = w.Qu.data();
  char* free_ = w.free_.data();
  char* clamped0 = w.clamped0.data();
  for (int k = N - 1; k >= 0; --k) {
    const T* __restrict Fk = F + static_cast<int64_t>(k) * n * nz;
    const T* __restrict qz = lz + static_cast<int64_t>(k) * nz;
    const T* __restrict qzz = lzz + static_cast<int64_t>(k) * nz * nz;
    // Q_z = l_z + F' V_x ;  VF = V_xx F ;  Q_zz = l_zz + F' VF
    for (int j = 0; j < nz; ++j) Qz[j] = qz[j];
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < nz; ++j) Qz[j] += Vx[i] * Fk[i * nz + j];
    if constexpr (NS > 0 && MS > 0) {
      // sizes known: each output row accumulates in registers
      constexpr int NZ = NS + MS;
      for (int i = 0; i < NS; ++i) {  // VF = V_xx F
        T acc[NZ] = {};
        for (int l = 0; l < NS; ++l) {
          const T v = Vxx[i * NS + l];
          for (int j = 0; j < NZ; ++j) acc[j] += v * Fk[l * NZ + j];
        }
        for (int j = 0; j < NZ; ++j) VF[i * NZ + j] = acc[j];
      }
      for (int a = 0; a < NZ; ++a) {  // Q_zz = l_zz + F' VF
        T acc[NZ];
        for (int c = 0; c < NZ; ++c) acc[c] = qzz[a * NZ + c];
        for (int i = 0; i < NS; ++i) {
          const T f = Fk[i * NZ + a];
          for (int c = 0; c < NZ; ++c) acc[c] += f * VF[i * NZ + c];
        }
        for (int c = 0; c < NZ; ++c) Qzz[a * NZ + c] = acc[c];
      }
    } else {
      for (int i = 0; i < n; ++i) {
        for (int j = 0; j < nz; ++j) VF[i * nz + j] = T(0);
        for (int l = 0; l < n; ++l) {
          const T v = Vxx[i * n + l];
          for (int j = 0; j < nz; ++j) VF[i * nz + j] += v * Fk[l * nz + j];
        }
      }
      for (int a = 0; a < nz; ++a)
        for (int c = 0; c < nz; ++c) Qzz[a * nz + c] = qzz[a * nz + c];
      for (int i = 0; i < n; ++i)
        for (int a = 0; a < nz; ++a) {
          const T f = Fk[i * nz + a];
          for (int c = 0; c < nz; ++c) Qzz[a * nz + c] += f * VF[i * nz + c];
        }
    }
    // Q_uu symmetrised as in the reference; H = Q_uu + mu I
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < m; ++j) {
        const T q = T(0.5) * (Qzz[(n + i) * nz + n + j] + Qzz[(n + j) * nz + n + i]);
        Quu[i * m + j] = q;
        H[i * m + j] = q + (i == j ? mu : T(0));
      }
    const T* __restrict uk = u + static_cast<int64_t>(k) * m;
    const T* __restrict lok = lo + static_cast<int64_t>(k) * m;
    const T* __restrict hik = hi + static_cast<int64_t>(k) * m;
    T* __restrict kout = ks + static_cast<int64_t>(k) * m;
    T* __restrict Kout = Ks + static_cast<int64_t>(k) * m * n;
    for (int i = 0; i < m; ++i) {
      dlo[i] = lok[i] - uk[i];
      dhi[i] = hik[i] - uk[i];
      Qu[i] = Qz[n + i];
    }
    // unconstrained Newton step (k and K with one factorisation)
    const int c1 = 1 + n;
    for (int i = 0; i < m; ++i) {
      sol[i * c1] = Qu[i];
      for (int j = 0; j < n; ++j) sol[i * c1 + 1 + j] = Qzz[(n + i) * nz + j];  // Q_ux
    }
    cholesky(H, L, m);
    chol_solve(L, sol, m, c1);
    bool easy = true;
    for (int i = 0; i < m; ++i) {
      const T x0 = clip(T(0), dlo[i], dhi[i]);
      clamped0[i] = (x0 <= dlo[i] && Qu[i] > T(0)) || (x0 >= dhi[i] && Qu[i] < T(0));
      const T kf = -sol[i * c1];
      easy = easy && !clamped0[i] && x0 == T(0) && kf > dlo[i] && kf < dhi[i];
    }
    if (easy) {
      for (int i = 0; i < m; ++i) {
        kout[i] = -sol[i * c1];
        for (int j = 0; j < n; ++j) Kout[i * n + j] = -sol[i * c1 + 1 + j];
      }
    } else {
      box_qp(H, Qu, dlo, dhi, iters, m, w, kk, free_);
      masked(H, free_, w.Hf.data(), m);
      cholesky(w.Hf.data(), L, m);
      T* rhs = w.rhs.data();
      for (int i = 0; i < m; ++i)
        for (int j = 0; j < n; ++j) rhs[i * n + j] = free_[i] ? Qzz[(n + i) * nz + j] : T(0);
      chol_solve(L, rhs, m, n);
      for (int i = 0; i < m; ++i) {
        kout[i] = kk[i];
        for (int j = 0; j < n; ++j) Kout[i * n + j] = -rhs[i * n + j];
      }
    }
    // value update with the symmetrised Q_uu (no mu)
    for (int i = 0; i < m; ++i) {
      T s = T(0);
      for (int j = 0; j < m; ++j) s += Quu[i * m + j] * kout[j];
      Quuk[i] = s;
    }
    for (int j = 0; j < n; ++j) {
      T s = Qz[j];
      for (int i = 0; i < m; ++i)
        s += Kout[i * n + j] * (Quuk[i] + Qu[i]) + kout[i] * Qzz[(n + i) * nz + j];
      Vx[j] = s;
    }
    // M = Q_uu K + 2 Q_ux ;  V_xx = Q_xx + sym(K' M)
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < n; ++j) {
        T s = T(2) * Qzz[(n + i) * nz + j];
        for (int l = 0; l < m; ++l) s += Quu[i * m + l] * Kout[l * n + j];
        M[i * n + j] = s;
      }
    T* __restrict S = w.S.data();
    for (int a = 0; a < n; ++a) {
      for (int c = 0; c < n; ++c) S[a * n + c] = T(0);
      for (int i = 0; i < m; ++i) {
        const T ka = Kout[i * n + a];
        for (int c = 0; c < n; ++c) S[a * n + c] += ka * M[i * n + c];
      }
    }
    for (int a = 0; a < n; ++a)
      for (int c = 0; c < n; ++c)
        Vxx[a * n + c] = Qzz[a * nz + c] + T(0.5) * (S[a * n + c] + S[c * n + a]);
    for (int i = 0; i < m; ++i) {
      dv1 += kout[i] * Qu[i];
      dv2 += T(0.5) * kout[i] * Quuk[i];
    }
  }
  dv[0] = dv1;
  dv[1] = dv2;
}

template <typename T>
ffi::Error run(ffi::ThreadPool& pool, int64_t B, int N, int n, int m, ffi::AnyBuffer F,
               ffi::AnyBuffer lz, ffi::AnyBuffer lzz, ffi::AnyBuffer u, ffi::AnyBuffer lo,
               ffi::AnyBuffer hi, ffi::AnyBuffer VxN, ffi::AnyBuffer VxxN, ffi::AnyBuffer mu,
               ffi::AnyBuffer ks, ffi::AnyBuffer Ks, ffi::AnyBuffer dv, int iters) {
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
                            ffi::Result<ffi::AnyBuffer> dv, int64_t boxqp_iters,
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
  switch (F.element_type()) {
    case ffi::DataType::F64:
      return run<double>(pool, B, N, n, m, F, lz, lzz, u, lo, hi, VxN, VxxN, mu, *ks, *Ks, *dv, iters);
    case ffi::DataType::F32:
      return run<float>(pool, B, N, n, m, F, lz, lzz, u, lo, hi, VxN, VxxN, mu, *ks, *Ks, *dv, iters);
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
                                  .Ctx<ffi::ThreadPool>());
