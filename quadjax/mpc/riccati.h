// The backward Riccati sweep of the box-constrained Gauss-Newton DDP: one lane (sweep_lane) and
// blocks of lanes, lanes innermost (sweep_block, run_blocks); templates shared by riccati.cc's
// FFI handler and the fused OCP iteration of quadjax/ocp_step.cc; see riccati.cc.

#ifndef QUADJAX_RICCATI_H_
#define QUADJAX_RICCATI_H_

#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "ffi_parallel.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// The box QP's line search, written once in quadjax/mpc/boxqp.py and passed by the build
// (quadjax.mpc.native.build_flags: -DQUADJAX_BOXQP_ARMIJO=..., -DQUADJAX_BOXQP_STEPS=...).
#if !defined(QUADJAX_BOXQP_ARMIJO) || !defined(QUADJAX_BOXQP_STEPS)
#error "compile with quadjax.mpc.native.build_flags(): the box QP's constants come from boxqp.py"
#endif
constexpr double kArmijo = QUADJAX_BOXQP_ARMIJO;  // boxqp.ARMIJO
constexpr int kSteps = QUADJAX_BOXQP_STEPS;       // len(boxqp.LINE_STEPS): 1, 1/2, ..., then 0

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
QUADJAX_PINNED void box_qp(const T* H, const T* g, const T* lo, const T* hi, int iters, int m,
                           Work<T>& w, T* x, char* free_) {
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

// The stage QP's small dense steps, compiled once and called by both sweep_lane and sweep_block
// (QUADJAX_PINNED: one compiled copy; under the contract of ffi_parallel.h the bits would be the
// same inlined).
// The unconstrained Newton step: L = chol(H), sol = H^-1 sol (MS x C1).
template <typename T, int MS, int C1>
QUADJAX_PINNED void newton_solve(const T* H, T* L, T* sol) {
  cholesky(H, L, MS);
  chol_solve(L, sol, MS, C1);
}

// The bound-constrained step: k by projected Newton, K = -(H_ff)^-1 Q_ux on the free set (rows
// of Q_ux ld apart).
template <typename T, int NS, int MS>
QUADJAX_PINNED void constrained_step(const T* H, const T* Qu, const T* dlo, const T* dhi,
                                     const T* Qux, int ld, int iters, Work<T>& w, T* kout,
                                     T* Kout) {
  constexpr int n = NS, m = MS;
  T* kk = w.kk.data();
  char* free_ = w.free_.data();
  box_qp(H, Qu, dlo, dhi, iters, m, w, kk, free_);
  masked(H, free_, w.Hf.data(), m);
  T* L = w.L.data();
  cholesky(w.Hf.data(), L, m);
  T* rhs = w.rhs.data();
  for (int i = 0; i < m; ++i)
    for (int j = 0; j < n; ++j) rhs[i * n + j] = free_[i] ? Qux[i * ld + j] : T(0);
  chol_solve(L, rhs, m, n);
  for (int i = 0; i < m; ++i) {
    kout[i] = kk[i];
    for (int j = 0; j < n; ++j) Kout[i * n + j] = -rhs[i * n + j];
  }
}

// The stage's share of the predicted decrease: dv1 += k'Q_u, dv2 += 1/2 k'Q_uu k.
template <typename T, int MS>
QUADJAX_PINNED void decrease_terms(const T* k, const T* Qu, const T* Quuk, T* dv) {
  for (int i = 0; i < MS; ++i) {
    dv[0] += k[i] * Qu[i];
    dv[1] += T(0.5) * k[i] * Quuk[i];
  }
}

// The leading columns of F that are exactly those of the identity ([I; 0]): the position columns
// of a model whose vector field does not read the position (the stock model, the lag-aware one),
// checked per stage so a model that does read it (ground effect) takes the dense products.
constexpr int kIdentityColumns = 3;
template <typename T, int NS, int MS, int J>
inline bool identity_columns(const T* __restrict Fk) {
  constexpr int NZ = NS + MS;
  bool eye = NS >= J;
  for (int i = 0; i < NS; ++i)
    for (int j = 0; j < J; ++j) eye = eye && Fk[i * NZ + j] == (i == j ? T(1) : T(0));
  return eye;
}

// A row of C values held in registers: C / W vectors of W = 32 bytes / sizeof(T) and C % W scalars.
// add(a, p) is row += a * p[0..C) element by element, each element's multiply and add the same as the
// scalar loop's (acc[j] += a * p[j], rounded twice: no contraction), so a product accumulated with it has
// the scalar loop's bits; the compiler keeps the vectors in registers, where it kept the scalar
// loop's array on the stack.
template <typename T, int C>
struct RegisterRow {
  static constexpr int W = 32 / static_cast<int>(sizeof(T)), NV = C / W, NR = C % W;
  typedef T V __attribute__((vector_size(32)));
  V v[NV > 0 ? NV : 1];
  T r[NR > 0 ? NR : 1];
  static V load(const T* p) {
    V x;
    __builtin_memcpy(&x, p, sizeof(V));
    return x;
  }
  void set(const T* p) {
#pragma GCC unroll 8
    for (int k = 0; k < NV; ++k) v[k] = load(p + k * W);
#pragma GCC unroll 8
    for (int k = 0; k < NR; ++k) r[k] = p[NV * W + k];
  }
  void zero() {
#pragma GCC unroll 8
    for (int k = 0; k < NV; ++k) v[k] = V{};
#pragma GCC unroll 8
    for (int k = 0; k < NR; ++k) r[k] = T(0);
  }
  void add(T a, const T* p) {
#pragma GCC unroll 8
    for (int k = 0; k < NV; ++k) v[k] += a * load(p + k * W);
#pragma GCC unroll 8
    for (int k = 0; k < NR; ++k) r[k] += a * p[NV * W + k];
  }
  // p[j] = q[j] + 1/2 (row[j] + other[j]), each element as the scalar expression
  void half_sum_plus(const RegisterRow& other, const T* q, T* p) const {
#pragma GCC unroll 8
    for (int k = 0; k < NV; ++k) {
      const V x = load(q + k * W) + T(0.5) * (v[k] + other.v[k]);
      __builtin_memcpy(p + k * W, &x, sizeof(V));
    }
#pragma GCC unroll 8
    for (int k = 0; k < NR; ++k) p[NV * W + k] = q[NV * W + k] + T(0.5) * (r[k] + other.r[k]);
  }
  void store(T* p) const {
#pragma GCC unroll 8
    for (int k = 0; k < NV; ++k) __builtin_memcpy(p + k * W, &v[k], sizeof(V));
#pragma GCC unroll 8
    for (int k = 0; k < NR; ++k) p[NV * W + k] = r[k];
  }
};

// Columns [C0, C0 + C) of a row as NV 32-byte vectors, the last one ending at C0 + C (it overlaps
// the one before it where W does not divide C: those columns are computed twice, alike).
template <typename T, int C0, int C>
struct Span {
  using Row = RegisterRow<T, C>;
  using V = typename Row::V;
  static constexpr int W = Row::W;
  static_assert(C >= W, "a span is at least one vector wide");
  static constexpr int NV = (C + W - 1) / W;
  static constexpr int off(int k) { return C0 + (W * k + W <= C ? W * k : C - W); }
  static V load(const T* p) { return Row::load(p); }
  static void store(T* p, const V& x) { __builtin_memcpy(p, &x, sizeof(V)); }
};

// R rows of a product over the span's columns: out_r = init_r + sum_{l0 <= l < l1} a_r[l] P_l (a_r's
// elements astride apart, P's rows ld apart; init null: zero). Each element accumulates as
// RegisterRow::add does (one multiply-add per l, in the order of l), so the bits are the same; the
// R rows share each load of P_l (held in a register for all R, where the compiler would otherwise
// fold one load into each multiply-add: the loads, not the multiply-adds, bound these products).
template <typename T, class Sp, int R>
QUADJAX_INLINED void rows_times(const T* const* a, int astride, const T* P, int ld, int l0,
                                int l1, const T* const* init, T* const* out) {
  typedef typename Sp::V V;
  constexpr int NV = Sp::NV;
  V acc[R][NV];
#pragma GCC unroll 4
  for (int r = 0; r < R; ++r)
#pragma GCC unroll 8
    for (int k = 0; k < NV; ++k) acc[r][k] = init ? Sp::load(init[r] + Sp::off(k)) : V{};
  for (int l = l0; l < l1; ++l) {
    V p[NV];
#pragma GCC unroll 8
    for (int k = 0; k < NV; ++k) {
      p[k] = Sp::load(P + l * ld + Sp::off(k));
#if defined(__AVX__)  // a 32-byte vector fits one x86 register (a scheduling hint, no arithmetic)
      if (R > 1) asm("" : "+x"(p[k]));  // materialised once, in a register
#endif
    }
#pragma GCC unroll 4
    for (int r = 0; r < R; ++r) {
      const T s = a[r][l * astride];
#pragma GCC unroll 8
      for (int k = 0; k < NV; ++k) acc[r][k] += s * p[k];
    }
  }
#pragma GCC unroll 4
  for (int r = 0; r < R; ++r)
#pragma GCC unroll 8
    for (int k = 0; k < NV; ++k) Sp::store(out[r] + Sp::off(k), acc[r][k]);
}

// VF = V_xx F and Q_zz = l_zz + F' VF with sizes known, in register tiles of two rows. The products
// skip F's exact zeros where that is cheap to know: with the first J columns of F those of the
// identity, their columns of VF are copies of V_xx's; a row of Q_zz sums over the rows from the
// first to the last nonzero of F's column (a position-free model's rate rows are zero in the
// position, attitude and velocity columns), two rows at a time where those ranges agree. Q_zz's
// state rows are computed over the state columns only (Q_xu is never read). Only terms that are
// exactly zero are left out (or a product by exactly one), the rest in the same order, so the
// result is the dense products' bit for bit.
template <typename T, int NS, int MS, int J>
QUADJAX_PINNED void stage_products(const T* __restrict Fk, const T* __restrict Vxx,
                                   const T* __restrict qzz, T* __restrict VF, T* __restrict Qzz) {
  constexpr int NZ = NS + MS;
  using SV = Span<T, J, NZ - J>;  // VF's computed columns
  using SX = Span<T, 0, NS>;      // a state row's columns of Q_zz
  using SZ = Span<T, 0, NZ>;      // an input row's
  // two rows a tile where their accumulators and the shared row fit in the 16 vector registers
  constexpr int RV = SV::NV <= 5 ? 2 : 1, RX = SX::NV <= 5 ? 2 : 1, RZ = SZ::NV <= 5 ? 2 : 1;
  int i = 0;
  for (; i + RV <= NS; i += RV) {
    const T* a[RV];
    T* o[RV];
    for (int r = 0; r < RV; ++r) a[r] = Vxx + (i + r) * NS, o[r] = VF + (i + r) * NZ;
    rows_times<T, SV, RV>(a, 1, Fk, NZ, 0, NS, nullptr, o);
  }
  for (; i < NS; ++i) {
    const T* a[1] = {Vxx + i * NS};
    T* o[1] = {VF + i * NZ};
    rows_times<T, SV, 1>(a, 1, Fk, NZ, 0, NS, nullptr, o);
  }
  for (i = 0; i < NS; ++i)
    for (int j = 0; j < J; ++j) VF[i * NZ + j] = Vxx[i * NS + j];
  int lo[NZ], hi[NZ];  // the rows from the first to the last nonzero of each column of F
  for (int a = 0; a < NZ; ++a) {
    int i0 = 0, i1 = NS;
    while (i0 < i1 && Fk[i0 * NZ + a] == T(0)) ++i0;
    while (i1 > i0 && Fk[(i1 - 1) * NZ + a] == T(0)) --i1;
    lo[a] = i0;
    hi[a] = i1;
  }
  for (int a = 0; a < NZ;) {
    const bool state = a < NS;
    const bool two = (state ? RX : RZ) == 2 && a + 1 < (state ? NS : NZ) && lo[a] == lo[a + 1] &&
                     hi[a] == hi[a + 1];
    const T* f[2] = {Fk + a, Fk + a + 1};
    const T* q[2] = {qzz + a * NZ, qzz + (a + 1) * NZ};
    T* o[2] = {Qzz + a * NZ, Qzz + (a + 1) * NZ};
    if (state) {
      if (two) rows_times<T, SX, RX>(f, NZ, VF, NZ, lo[a], hi[a], q, o);
      else rows_times<T, SX, 1>(f, NZ, VF, NZ, lo[a], hi[a], q, o);
    } else {
      if (two) rows_times<T, SZ, RZ>(f, NZ, VF, NZ, lo[a], hi[a], q, o);
      else rows_times<T, SZ, 1>(f, NZ, VF, NZ, lo[a], hi[a], q, o);
    }
    a += two ? 2 : 1;
  }
}

// What a sweep waits on before each stage, if anything: stage k's inputs (F_k, l_z, l_zz) being
// written by another thread (ocp_step.h's pipelined single solve). until(k) returns once they
// are. Set per thread (stage_ready) rather than passed, so that sweep_lane's signature, and with
// it every caller's compiled copy (GCC clones a function for a constant argument), stays as it is.
struct StageReady {
  virtual void until(int k) const = 0;
};
thread_local const StageReady* stage_ready = nullptr;

// One lane's sweep. NS, MS > 0 fix n and m at compile time (then equal to n, m).
template <typename T, int NS, int MS>
QUADJAX_PINNED void sweep_lane(int N, int n_, int m_, const T* F, const T* lz, const T* lzz,
                               const T* u, const T* lo, const T* hi, const T* VxN, const T* VxxN,
                               T mu, int iters, T* ks, T* Ks, T* dv, Work<T>& w) {
  const StageReady* ready = stage_ready;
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
    if (ready != nullptr) ready->until(k);
    const T* __restrict Fk = F + static_cast<int64_t>(k) * n * nz;
    const T* __restrict qz = lz + static_cast<int64_t>(k) * nz;
    const T* __restrict qzz = lzz + static_cast<int64_t>(k) * nz * nz;
    // Q_z = l_z + F' V_x ;  VF = V_xx F ;  Q_zz = l_zz + F' VF
    if constexpr (NS > 0 && MS > 0) {  // the row accumulated in registers (the same sums)
      RegisterRow<T, NS + MS> acc;
      acc.set(qz);
      for (int i = 0; i < NS; ++i) acc.add(Vx[i], Fk + i * (NS + MS));
      acc.store(Qz);
    } else {
      for (int j = 0; j < nz; ++j) Qz[j] = qz[j];
      for (int i = 0; i < n; ++i)
        for (int j = 0; j < nz; ++j) Qz[j] += Vx[i] * Fk[i * nz + j];
    }
    if constexpr (NS > 0 && MS > 0) {
      if (identity_columns<T, NS, MS, kIdentityColumns>(Fk))
        stage_products<T, NS, MS, kIdentityColumns>(Fk, Vxx, qzz, VF, Qzz);
      else
        stage_products<T, NS, MS, 0>(Fk, Vxx, qzz, VF, Qzz);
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
    if constexpr (NS > 0 && MS > 0) {
      newton_solve<T, MS, 1 + NS>(H, L, sol);
    } else {
      cholesky(H, L, m);
      chol_solve(L, sol, m, c1);
    }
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
    } else if constexpr (NS > 0 && MS > 0) {
      constrained_step<T, NS, MS>(H, Qu, dlo, dhi, Qzz + n * nz, nz, iters, w, kout, Kout);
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
    if constexpr (NS > 0 && MS > 0) {  // each row of M in registers (the same sums)
      for (int i = 0; i < MS; ++i) {
        T two[NS];
        for (int j = 0; j < NS; ++j) two[j] = T(2) * Qzz[(NS + i) * (NS + MS) + j];
        RegisterRow<T, NS> acc;
        acc.set(two);
        for (int l = 0; l < MS; ++l) acc.add(Quu[i * MS + l], Kout + l * NS);
        acc.store(M + i * NS);
      }
    } else {
      for (int i = 0; i < m; ++i)
        for (int j = 0; j < n; ++j) {
          T s = T(2) * Qzz[(n + i) * nz + j];
          for (int l = 0; l < m; ++l) s += Quu[i * m + l] * Kout[l * n + j];
          M[i * n + j] = s;
        }
    }
    if constexpr (NS > 0 && MS > 0) {
      // row a of S = K' M and column a of S (row a of M' K: the same products, factors swapped)
      // in registers, then V_xx's row a = Q_xx's + 1/2 (S + S') without S in memory
      for (int a = 0; a < NS; ++a) {
        RegisterRow<T, NS> row, col;
        row.zero();
        col.zero();
        for (int i = 0; i < MS; ++i) {
          row.add(Kout[i * NS + a], M + i * NS);
          col.add(M[i * NS + a], Kout + i * NS);
        }
        row.half_sum_plus(col, Qzz + a * (NS + MS), Vxx + a * NS);
      }
    } else {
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
    }
    if constexpr (NS > 0 && MS > 0) {
      T d[2] = {dv1, dv2};
      decrease_terms<T, MS>(kout, Qu, Quuk, d);
      dv1 = d[0];
      dv2 = d[1];
    } else {
      for (int i = 0; i < m; ++i) {
        dv1 += kout[i] * Qu[i];
        dv2 += T(0.5) * kout[i] * Quuk[i];
      }
    }
  }
  dv[0] = dv1;
  dv[1] = dv2;
}


// A block of L lanes with lanes innermost: every per-stage array is laid out [row][col][lane], so
// the loops over the lanes vectorise. Each lane performs exactly the scalar operations of
// sweep_lane<T, NS, MS> in the same order (the same expressions, statement by statement, each
// multiply and add rounded on its own under the contract of ffi_parallel.h; the 4 x 4 factorisations, the stage QP and
// the decrease terms call the one compiled copy of newton_solve, constrained_step and
// decrease_terms), so its results are
// bit-identical to sweep_lane's, which tests check.
template <typename T, int NS, int MS, int L>
struct LaneWork {
  static constexpr int NZ = NS + MS, C1 = 1 + NS;
  typedef T V __attribute__((vector_size(L * sizeof(T))));  // one element per lane
  alignas(64) T Vx[NS * L], Vxx[NS * NS * L], Qz[NZ * L], F[NS * NZ * L], VF[NS * NZ * L];
  alignas(64) T Qzz[NZ * NZ * L], Quu[MS * MS * L], H[MS * MS * L];
  alignas(64) T sol[MS * C1 * L], Quuk[MS * L], M[MS * NS * L], S[NS * NS * L];
  alignas(64) T kout[MS * L], Kout[MS * NS * L], Qu[MS * L], dlo[MS * L], dhi[MS * L];
  alignas(64) T dv1[L], dv2[L], mu[L];
  alignas(64) T hs[MS * MS], ls[MS * MS], ss[MS * C1], qus[MS], los[MS], his[MS], rhs[MS * NS];
  alignas(64) T kk[MS], ks[MS * NS];
  char easy[L];
};

template <typename T, int NS, int MS, int L>
void sweep_block(int N, const T* const* Fp, const T* const* lzp, const T* const* lzzp,
                 const T* const* up, const T* const* lop, const T* const* hip,
                 const T* const* VxNp, const T* const* VxxNp, const T* mup, int iters,
                 T* const* ksp, T* const* Ksp, T* const* dvp, LaneWork<T, NS, MS, L>& w,
                 Work<T>& sw) {
  constexpr int n = NS, m = MS, nz = NS + MS, c1 = 1 + NS;
  T* __restrict Vx = w.Vx;
  T* __restrict Vxx = w.Vxx;
  T* __restrict Qz = w.Qz;
  T* __restrict Fk = w.F;
  T* __restrict VF = w.VF;
  T* __restrict Qzz = w.Qzz;
  T* __restrict Quu = w.Quu;
  T* __restrict H = w.H;
  T* __restrict sol = w.sol;
  T* __restrict Quuk = w.Quuk;
  T* __restrict M = w.M;
  T* __restrict S = w.S;
  T* __restrict kout = w.kout;
  T* __restrict Kout = w.Kout;
  T* __restrict Qu = w.Qu;
  T* __restrict dlo = w.dlo;
  T* __restrict dhi = w.dhi;
  T* __restrict dv1 = w.dv1;
  T* __restrict dv2 = w.dv2;
  T* __restrict mu = w.mu;
  for (int l = 0; l < L; ++l) {
    for (int i = 0; i < n; ++i) Vx[i * L + l] = VxNp[l][i];
    for (int i = 0; i < n * n; ++i) Vxx[i * L + l] = VxxNp[l][i];
    dv1[l] = T(0);
    dv2[l] = T(0);
    mu[l] = mup[l];
  }
  for (int k = N - 1; k >= 0; --k) {
    const int64_t oF = static_cast<int64_t>(k) * n * nz, oz = static_cast<int64_t>(k) * nz;
    const int64_t ozz = static_cast<int64_t>(k) * nz * nz, om = static_cast<int64_t>(k) * m;
    if (k > 0)  // the next stage's operands of every lane, L streams that hardware prefetch misses
      for (int l = 0; l < L; ++l) {
        const char* f = reinterpret_cast<const char*>(Fp[l] + oF - n * nz);
        const char* q = reinterpret_cast<const char*>(lzzp[l] + ozz - nz * nz);
        for (int b = 0; b < n * nz * int(sizeof(T)); b += 64) __builtin_prefetch(f + b);
        for (int b = 0; b < nz * nz * int(sizeof(T)); b += 64) __builtin_prefetch(q + b);
      }
    for (int l = 0; l < L; ++l) {
      const T* __restrict src = Fp[l] + oF;
      for (int i = 0; i < n * nz; ++i) Fk[i * L + l] = src[i];
      const T* __restrict q = lzp[l] + oz;
      for (int j = 0; j < nz; ++j) Qz[j * L + l] = q[j];
    }
    // Q_z = l_z + F' V_x
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < nz; ++j)
        for (int l = 0; l < L; ++l) Qz[j * L + l] += Vx[i * L + l] * Fk[(i * nz + j) * L + l];
    // VF = V_xx F: a row of VF in nz vector registers, one lane per vector element
    using V = typename LaneWork<T, NS, MS, L>::V;
    {
      const V* __restrict Fv = reinterpret_cast<const V*>(Fk);
      const V* __restrict Vv = reinterpret_cast<const V*>(Vxx);
      V* __restrict VFv = reinterpret_cast<V*>(VF);
      // tiles of 2 rows x J columns in registers (each element still sums over q in order)
      constexpr int J = (nz + 1) / 2;
      for (int i = 0; i < n; i += 2) {
        const int i1 = i + 1 < n ? i + 1 : i;
        for (int j0 = 0; j0 < nz; j0 += J) {
          const int nj = nz - j0 < J ? nz - j0 : J;
          V a0[J], a1[J];
          for (int j = 0; j < J; ++j) a0[j] = a1[j] = V{};
          for (int q = 0; q < n; ++q) {
            const V v0 = Vv[i * n + q], v1 = Vv[i1 * n + q];
            for (int j = 0; j < J; ++j) {
              if (j < nj) {
                const V f = Fv[q * nz + j0 + j];
                a0[j] += v0 * f;
                a1[j] += v1 * f;
              }
            }
          }
          for (int j = 0; j < nj; ++j) VFv[i * nz + j0 + j] = a0[j];
          for (int j = 0; j < nj; ++j) VFv[i1 * nz + j0 + j] = a1[j];
        }
      }
    }
    // Q_zz = l_zz + F' VF
    for (int l = 0; l < L; ++l) {
      const T* __restrict q = lzzp[l] + ozz;
      for (int i = 0; i < nz * nz; ++i) Qzz[i * L + l] = q[i];
    }
    {
      const V* __restrict Fv = reinterpret_cast<const V*>(Fk);
      const V* __restrict VFv = reinterpret_cast<const V*>(VF);
      V* __restrict Qv = reinterpret_cast<V*>(Qzz);
      constexpr int J = (nz + 1) / 2;
      for (int a = 0; a < nz; a += 2) {
        const int a1 = a + 1 < nz ? a + 1 : a;
        for (int c0 = 0; c0 < nz; c0 += J) {
          const int nc = nz - c0 < J ? nz - c0 : J;
          V b0[J], b1[J];
          for (int c = 0; c < J; ++c) {
            b0[c] = c < nc ? Qv[a * nz + c0 + c] : V{};
            b1[c] = c < nc ? Qv[a1 * nz + c0 + c] : V{};
          }
          for (int i = 0; i < n; ++i) {
            const V f0 = Fv[i * nz + a], f1 = Fv[i * nz + a1];
            for (int c = 0; c < J; ++c) {
              if (c < nc) {
                const V g = VFv[i * nz + c0 + c];
                b0[c] += f0 * g;
                b1[c] += f1 * g;
              }
            }
          }
          // row a1 == a (the last, odd row) computed twice: store the same values
          for (int c = 0; c < nc; ++c) Qv[a1 * nz + c0 + c] = b1[c];
          for (int c = 0; c < nc; ++c) Qv[a * nz + c0 + c] = b0[c];
        }
      }
    }
    // Q_uu symmetrised as in the reference; H = Q_uu + mu I
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < m; ++j)
        for (int l = 0; l < L; ++l) {
          const T q = T(0.5) * (Qzz[((n + i) * nz + n + j) * L + l] + Qzz[((n + j) * nz + n + i) * L + l]);
          Quu[(i * m + j) * L + l] = q;
          H[(i * m + j) * L + l] = q + (i == j ? mu[l] : T(0));
        }
    for (int l = 0; l < L; ++l)
      for (int i = 0; i < m; ++i) {
        dlo[i * L + l] = lop[l][om + i] - up[l][om + i];
        dhi[i * L + l] = hip[l][om + i] - up[l][om + i];
      }
    for (int i = 0; i < m; ++i)
      for (int l = 0; l < L; ++l) Qu[i * L + l] = Qz[(n + i) * L + l];
    // unconstrained Newton step (k and K with one factorisation): cholesky, chol_solve
    for (int i = 0; i < m; ++i)
      for (int l = 0; l < L; ++l) {
        sol[(i * c1) * L + l] = Qu[i * L + l];
        for (int j = 0; j < n; ++j) sol[(i * c1 + 1 + j) * L + l] = Qzz[((n + i) * nz + j) * L + l];
      }
    for (int l = 0; l < L; ++l) {
      for (int i = 0; i < m * m; ++i) w.hs[i] = H[i * L + l];
      for (int i = 0; i < m * c1; ++i) w.ss[i] = sol[i * L + l];
      newton_solve<T, MS, 1 + NS>(w.hs, w.ls, w.ss);
      for (int i = 0; i < m * c1; ++i) sol[i * L + l] = w.ss[i];
    }
    bool all_easy = true;
    for (int l = 0; l < L; ++l) {
      bool easy = true;
      for (int i = 0; i < m; ++i) {
        const T lo_ = dlo[i * L + l], hi_ = dhi[i * L + l], qu = Qu[i * L + l];
        const T x0 = clip(T(0), lo_, hi_);
        const bool clamped0 = (x0 <= lo_ && qu > T(0)) || (x0 >= hi_ && qu < T(0));
        const T kf = -sol[(i * c1) * L + l];
        easy = easy && !clamped0 && x0 == T(0) && kf > lo_ && kf < hi_;
      }
      w.easy[l] = easy;
      all_easy = all_easy && easy;
    }
    for (int i = 0; i < m; ++i)
      for (int l = 0; l < L; ++l) {
        kout[i * L + l] = -sol[(i * c1) * L + l];
        for (int j = 0; j < n; ++j) Kout[(i * n + j) * L + l] = -sol[(i * c1 + 1 + j) * L + l];
      }
    if (!all_easy) {
      for (int l = 0; l < L; ++l) {
        if (w.easy[l]) continue;
        // this lane's stage QP by the scalar code of sweep_lane
        for (int i = 0; i < m * m; ++i) w.hs[i] = H[i * L + l];
        for (int i = 0; i < m; ++i) {
          w.qus[i] = Qu[i * L + l];
          w.los[i] = dlo[i * L + l];
          w.his[i] = dhi[i * L + l];
          for (int j = 0; j < n; ++j) w.rhs[i * n + j] = Qzz[((n + i) * nz + j) * L + l];
        }
        constrained_step<T, NS, MS>(w.hs, w.qus, w.los, w.his, w.rhs, n, iters, sw, w.kk, w.ks);
        for (int i = 0; i < m; ++i) {
          kout[i * L + l] = w.kk[i];
          for (int j = 0; j < n; ++j) Kout[(i * n + j) * L + l] = w.ks[i * n + j];
        }
      }
    }
    for (int l = 0; l < L; ++l) {
      T* __restrict ko = ksp[l] + om;
      T* __restrict Ko = Ksp[l] + om * n;
      for (int i = 0; i < m; ++i) ko[i] = kout[i * L + l];
      for (int i = 0; i < m * n; ++i) Ko[i] = Kout[i * L + l];
    }
    // value update with the symmetrised Q_uu (no mu)
    for (int i = 0; i < m; ++i)
      for (int l = 0; l < L; ++l) {
        T s = T(0);
        for (int j = 0; j < m; ++j) s += Quu[(i * m + j) * L + l] * kout[j * L + l];
        Quuk[i * L + l] = s;
      }
    for (int j = 0; j < n; ++j)
      for (int l = 0; l < L; ++l) {
        T s = Qz[j * L + l];
        for (int i = 0; i < m; ++i)
          s += Kout[(i * n + j) * L + l] * (Quuk[i * L + l] + Qu[i * L + l]) +
               kout[i * L + l] * Qzz[((n + i) * nz + j) * L + l];
        Vx[j * L + l] = s;
      }
    // M = Q_uu K + 2 Q_ux ;  V_xx = Q_xx + sym(K' M)
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < n; ++j)
        for (int l = 0; l < L; ++l) {
          T s = T(2) * Qzz[((n + i) * nz + j) * L + l];
          for (int q = 0; q < m; ++q) s += Quu[(i * m + q) * L + l] * Kout[(q * n + j) * L + l];
          M[(i * n + j) * L + l] = s;
        }
    {
      const V* __restrict Kv = reinterpret_cast<const V*>(Kout);
      const V* __restrict Mv = reinterpret_cast<const V*>(M);
      V* __restrict Sv = reinterpret_cast<V*>(S);
      for (int a = 0; a < n; ++a) {
        V acc[n];
        for (int c = 0; c < n; ++c) acc[c] = V{};
        for (int i = 0; i < m; ++i) {
          const V ka = Kv[i * n + a];
          for (int c = 0; c < n; ++c) acc[c] += ka * Mv[i * n + c];
        }
        for (int c = 0; c < n; ++c) Sv[a * n + c] = acc[c];
      }
    }
    for (int a = 0; a < n; ++a)
      for (int c = 0; c < n; ++c)
        for (int l = 0; l < L; ++l)
          Vxx[(a * n + c) * L + l] =
              Qzz[(a * nz + c) * L + l] + T(0.5) * (S[(a * n + c) * L + l] + S[(c * n + a) * L + l]);
    for (int l = 0; l < L; ++l) {
      T kl[MS], ql[MS], pl[MS], d[2] = {dv1[l], dv2[l]};
      for (int i = 0; i < m; ++i) {
        kl[i] = kout[i * L + l];
        ql[i] = Qu[i * L + l];
        pl[i] = Quuk[i * L + l];
      }
      decrease_terms<T, MS>(kl, ql, pl, d);
      dv1[l] = d[0];
      dv2[l] = d[1];
    }
  }
  for (int l = 0; l < L; ++l) {
    dvp[l][0] = dv1[l];
    dvp[l][1] = dv2[l];
  }
}

// Blocks of L lanes by sweep_block (lanes [b0, b0 + L)), the B % L lanes left by sweep_lane.
template <typename T, int NS, int MS, int L>
void run_blocks(ffi::ThreadPool& pool, int64_t B, int N, const T* pF, const T* plz, const T* plzz,
                const T* pu, const T* plo, const T* phi, const T* pV, const T* pVV, const T* pmu,
                T* pks, T* pKs, T* pdv, int iters) {
  constexpr int n = NS, m = MS, nz = NS + MS;
  const int64_t blocks = B / L, total = blocks + (B % L != 0);
  quadjax::parallel_for(pool, total, 1, [=](int64_t start, int64_t stop) {
    Work<T> sw(n, m);
    auto w = std::make_unique<LaneWork<T, NS, MS, L>>();
    for (int64_t blk = start; blk < stop; ++blk) {
      const int64_t b0 = blk * L;
      if (blk == blocks) {  // the lanes left over
        for (int64_t b = b0; b < B; ++b)
          sweep_lane<T, NS, MS>(N, n, m, pF + b * N * n * nz, plz + b * N * nz,
                                plzz + b * N * nz * nz, pu + b * N * m, plo + b * N * m,
                                phi + b * N * m, pV + b * n, pVV + b * n * n, pmu[b], iters,
                                pks + b * N * m, pKs + b * N * m * n, pdv + b * 2, sw);
        continue;
      }
      const T *F[L], *lz[L], *lzz[L], *u[L], *lo[L], *hi[L], *V[L], *VV[L];
      T *ks[L], *Ks[L], *dv[L];
      for (int l = 0; l < L; ++l) {
        const int64_t b = b0 + l;
        F[l] = pF + b * N * n * nz, lz[l] = plz + b * N * nz, lzz[l] = plzz + b * N * nz * nz;
        u[l] = pu + b * N * m, lo[l] = plo + b * N * m, hi[l] = phi + b * N * m;
        V[l] = pV + b * n, VV[l] = pVV + b * n * n;
        ks[l] = pks + b * N * m, Ks[l] = pKs + b * N * m * n, dv[l] = pdv + b * 2;
      }
      sweep_block<T, NS, MS, L>(N, F, lz, lzz, u, lo, hi, V, VV, pmu + b0, iters, ks, Ks, dv, *w,
                                sw);
    }
  });
}


}  // namespace

#endif  // QUADJAX_RICCATI_H_
