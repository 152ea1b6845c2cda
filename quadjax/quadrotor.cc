// Native RK4 kernels of the quadrotor model (quadjax/dynamics.py, quadjax/integrate.py) as XLA FFI
// handlers for the CPU: the step Jacobians of a whole horizon and the closed-loop (feedback policy)
// rollout of the DDP forward pass.
//
// The model is the one of dynamics.dynamics (2.3.10), (3.1.2)-(3.1.4), (4.3.1):
//
//   p' = v,  q' = 1/2 q o (0, w),  v' = R(q) e3 sum(T) / m - C_d v / m - g e3,
//   w' = J^-1 (P T - w x J w),
//
// integrated by integrate.rk4_step (classical RK4, zero-order hold, the quaternion renormalised after
// the step). Parameters arrive packed as [m, g, C_d, Jx, Jy, Jz, P (3 x 4 row-major), ts] (19 values,
// native_model.pack_params). The JAX functions are the reference; these kernels compute the same
// numbers to round-off. Jacobians are forward-mode: the ten non-position states and the four thrusts
// carry a 16-wide tangent (two padding lanes, so the tangent loops vectorise); the vector field does
// not depend on the position, whose columns of the step Jacobian are [I_3; 0]. Every leading axis of
// the operands is a batch axis (vmap_method="broadcast_all"). Derivatives of these results are not
// computed here: the Python wrappers differentiate the JAX reference instead.

#include <cmath>
#include <cstdint>
#include <string>

#include "mpc/ffi_parallel.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int kTangents = 16;  // 10 states (q, v, w) + 4 thrusts + 2 padding
constexpr int kParams = 19;

// A value and its derivatives with respect to the 14 seeded inputs.
template <typename T>
struct Dual {
  T v;
  alignas(64) T d[kTangents];
};

template <typename T>
inline Dual<T> constant(T v) {
  Dual<T> r;
  r.v = v;
  for (int i = 0; i < kTangents; ++i) r.d[i] = T(0);
  return r;
}

template <typename T>
inline Dual<T> seeded(T v, int i) {
  Dual<T> r = constant(v);
  r.d[i] = T(1);
  return r;
}

template <typename T>
inline Dual<T> operator+(const Dual<T>& a, const Dual<T>& b) {
  Dual<T> r;
  r.v = a.v + b.v;
  for (int i = 0; i < kTangents; ++i) r.d[i] = a.d[i] + b.d[i];
  return r;
}

template <typename T>
inline Dual<T> operator-(const Dual<T>& a, const Dual<T>& b) {
  Dual<T> r;
  r.v = a.v - b.v;
  for (int i = 0; i < kTangents; ++i) r.d[i] = a.d[i] - b.d[i];
  return r;
}

template <typename T>
inline Dual<T> operator-(const Dual<T>& a, T s) {
  Dual<T> r = a;
  r.v -= s;
  return r;
}

template <typename T>
inline Dual<T> operator-(const Dual<T>& a) {
  Dual<T> r;
  r.v = -a.v;
  for (int i = 0; i < kTangents; ++i) r.d[i] = -a.d[i];
  return r;
}

template <typename T>
inline Dual<T> operator*(const Dual<T>& a, const Dual<T>& b) {
  Dual<T> r;
  r.v = a.v * b.v;
  for (int i = 0; i < kTangents; ++i) r.d[i] = a.v * b.d[i] + b.v * a.d[i];
  return r;
}

template <typename T>
inline Dual<T> operator*(T s, const Dual<T>& a) {
  Dual<T> r;
  r.v = s * a.v;
  for (int i = 0; i < kTangents; ++i) r.d[i] = s * a.d[i];
  return r;
}

template <typename T>
inline Dual<T> operator*(const Dual<T>& a, T s) {
  return s * a;
}

template <typename T>
inline Dual<T> operator/(const Dual<T>& a, T s) {
  Dual<T> r;
  r.v = a.v / s;
  for (int i = 0; i < kTangents; ++i) r.d[i] = a.d[i] / s;
  return r;
}

template <typename T>
inline Dual<T> operator/(const Dual<T>& a, const Dual<T>& b) {
  Dual<T> r;
  r.v = a.v / b.v;
  const T inv = T(1) / b.v;
  for (int i = 0; i < kTangents; ++i) r.d[i] = (a.d[i] - r.v * b.d[i]) * inv;
  return r;
}

template <typename T>
inline T sqrt_(T a) {
  return std::sqrt(a);
}

template <typename T>
inline Dual<T> sqrt_(const Dual<T>& a) {
  Dual<T> r;
  r.v = std::sqrt(a.v);
  const T h = T(0.5) / r.v;
  for (int i = 0; i < kTangents; ++i) r.d[i] = h * a.d[i];
  return r;
}

template <typename T>
struct Params {
  T m, g, cd, J[3], P[12], ts;
  explicit Params(const T* p) : m(p[0]), g(p[1]), cd(p[2]), ts(p[18]) {
    for (int i = 0; i < 3; ++i) J[i] = p[3 + i];
    for (int i = 0; i < 12; ++i) P[i] = p[6 + i];
  }
};

// The vector field on r = [q(4), v(3), w(3)] (the position does not enter): r' and the velocity.
// S is T (values) or Dual<T> (values and tangents).
template <typename T, typename S>
inline void field(const S* r, const S* u, const Params<T>& p, S* dr) {
  const S &qw = r[0], &qx = r[1], &qy = r[2], &qz = r[3];
  const S &wx = r[7], &wy = r[8], &wz = r[9];
  // third column of R(q) (quaternion.quat_to_rotmat)
  const S c0 = T(2) * (qx * qz + qw * qy);
  const S c1 = T(2) * (qy * qz - qw * qx);
  const S c2 = qw * qw - qx * qx - qy * qy + qz * qz;
  const S thrust = (u[0] + u[1]) + (u[2] + u[3]);
  const S tm = thrust / p.m;
  const T dm = p.cd / p.m;
  // q' = 1/2 q o (0, w)
  dr[0] = T(-0.5) * ((qx * wx + qy * wy) + qz * wz);
  dr[1] = T(0.5) * (qw * wx + (qy * wz - qz * wy));
  dr[2] = T(0.5) * (qw * wy + (qz * wx - qx * wz));
  dr[3] = T(0.5) * (qw * wz + (qx * wy - qy * wx));
  dr[4] = c0 * tm - dm * r[4];
  dr[5] = c1 * tm - dm * r[5];
  dr[6] = (c2 * tm - dm * r[6]) - p.g;
  // w' = (P T - w x J w) / J
  const S jx = p.J[0] * wx, jy = p.J[1] * wy, jz = p.J[2] * wz;
  const S cr[3] = {wy * jz - wz * jy, wz * jx - wx * jz, wx * jy - wy * jx};
  for (int i = 0; i < 3; ++i) {
    const S tau = ((p.P[4 * i] * u[0] + p.P[4 * i + 1] * u[1]) + p.P[4 * i + 2] * u[2]) +
                  p.P[4 * i + 3] * u[3];
    dr[7 + i] = (tau - cr[i]) / p.J[i];
  }
}

// One RK4 step: (p, r) -> (pn, rn); quaternion renormalised.
template <typename T, typename S>
inline void rk4(const S* p, const S* r, const S* u, const Params<T>& prm, S* pn, S* rn) {
  const T h = prm.ts, h2 = T(0.5) * prm.ts, h6 = prm.ts / T(6);
  S k1[10], k2[10], k3[10], k4[10], y[10];
  field(r, u, prm, k1);
  for (int i = 0; i < 10; ++i) y[i] = r[i] + h2 * k1[i];
  field(y, u, prm, k2);
  const S v2[3] = {y[4], y[5], y[6]};
  for (int i = 0; i < 10; ++i) y[i] = r[i] + h2 * k2[i];
  field(y, u, prm, k3);
  const S v3[3] = {y[4], y[5], y[6]};
  for (int i = 0; i < 10; ++i) y[i] = r[i] + h * k3[i];
  field(y, u, prm, k4);
  for (int i = 0; i < 3; ++i)
    pn[i] = p[i] + h6 * (((r[4 + i] + T(2) * v2[i]) + T(2) * v3[i]) + y[4 + i]);
  for (int i = 0; i < 10; ++i) rn[i] = r[i] + h6 * (((k1[i] + T(2) * k2[i]) + T(2) * k3[i]) + k4[i]);
  const S nrm = sqrt_((rn[0] * rn[0] + rn[1] * rn[1]) + (rn[2] * rn[2] + rn[3] * rn[3]));
  for (int i = 0; i < 4; ++i) rn[i] = rn[i] / nrm;
}

template <typename T>
inline void step_values(const T* x, const T* u, const Params<T>& prm, T* xn) {
  rk4(x, x + 3, u, prm, xn, xn + 3);
}

// F = [df/dx df/du] (13 x 17, row-major) of one step.
template <typename T>
inline void step_jacobian(const T* x, const T* u, const Params<T>& prm, T* F) {
  Dual<T> p[3], r[10], ud[4], pn[3], rn[10];
  for (int i = 0; i < 3; ++i) p[i] = constant(x[i]);
  for (int i = 0; i < 10; ++i) r[i] = seeded(x[3 + i], i);
  for (int j = 0; j < 4; ++j) ud[j] = seeded(u[j], 10 + j);
  rk4(p, r, ud, prm, pn, rn);
  for (int i = 0; i < 13; ++i) {
    const Dual<T>& o = i < 3 ? pn[i] : rn[i - 3];
    T* row = F + 17 * i;
    for (int j = 0; j < 3; ++j) row[j] = (i == j) ? T(1) : T(0);
    for (int t = 0; t < 14; ++t) row[3 + t] = o.d[t];
  }
}

template <typename T>
void jacobians(ffi::ThreadPool& pool, int64_t B, int64_t N, const T* xs, const T* us,
               const T* prm, T* F) {
  // every stage of every lane is independent (~0.5 us each): tasks of 64 stages or more
  quadjax::parallel_for(pool, B * N, 64, [=](int64_t start, int64_t stop) {
    for (int64_t s = start; s < stop; ++s) {
      const Params<T> p(prm + (s / N) * kParams);
      step_jacobian(xs + 13 * s, us + 4 * s, p, F + 13 * 17 * s);
    }
  });
}

// x_{k+1} = step(x_k, clip(ub_k + alpha k_k + K_k (x_k - xb_k), lo_k, hi_k)), x_0 = xb_0.
template <typename T>
void rollout_lane(int64_t b, int64_t N, const T* xb, const T* ub, const T* ks, const T* Ks,
                  const T* lo, const T* hi, const T* alpha, const T* prm, T* xs, T* us) {
    const Params<T> p(prm + b * kParams);
    const T a = alpha[b];
    const T* xb_b = xb + b * (N + 1) * 13;
    T* xs_b = xs + b * (N + 1) * 13;
    for (int i = 0; i < 13; ++i) xs_b[i] = xb_b[i];
    for (int64_t k = 0; k < N; ++k) {
      const int64_t s = b * N + k;
      const T* x = xs_b + 13 * k;
      T dx[13];
      for (int i = 0; i < 13; ++i) dx[i] = x[i] - xb_b[13 * k + i];
      T* u = us + 4 * s;
      for (int j = 0; j < 4; ++j) {
        const T* Kj = Ks + (4 * s + j) * 13;
        T fb = T(0);
        for (int i = 0; i < 13; ++i) fb += Kj[i] * dx[i];
        T v = (ub[4 * s + j] + a * ks[4 * s + j]) + fb;
        v = std::fmax(v, lo[4 * s + j]);
        u[j] = std::fmin(v, hi[4 * s + j]);
      }
      step_values(x, u, p, xs_b + 13 * (k + 1));
    }
}

template <typename T>
void policy_rollout(ffi::ThreadPool& pool, int64_t B, int64_t N, const T* xb, const T* ub,
                    const T* ks, const T* Ks, const T* lo, const T* hi, const T* alpha,
                    const T* prm, T* xs, T* us) {
  quadjax::parallel_for(pool, B, 4, [=](int64_t start, int64_t stop) {
    for (int64_t b = start; b < stop; ++b)
      rollout_lane(b, N, xb, ub, ks, Ks, lo, hi, alpha, prm, xs, us);
  });
}

ffi::Error check(const ffi::AnyBuffer& b, int64_t count, ffi::DataType t, const char* what) {
  if (static_cast<int64_t>(b.element_count()) != count)
    return ffi::Error::InvalidArgument(std::string("quadrotor kernel: bad size of ") + what);
  if (b.element_type() != t)
    return ffi::Error::InvalidArgument(std::string("quadrotor kernel: dtype of ") + what);
  return ffi::Error::Success();
}

template <typename T>
const T* in(const ffi::AnyBuffer& b) {
  return static_cast<const T*>(b.untyped_data());
}

// The batch size (product of the leading axes) and N of an operand (..., N, last).
bool batch_and_steps(const ffi::AnyBuffer& b, int64_t last, int64_t* B, int64_t* N) {
  const auto d = b.dimensions();
  const int r = static_cast<int>(d.size());
  if (r < 2 || d[r - 1] != last) return false;
  *B = 1;
  for (int i = 0; i < r - 2; ++i) *B *= d[i];
  *N = d[r - 2];
  return true;
}

ffi::Error JacobiansImpl(ffi::AnyBuffer xs, ffi::AnyBuffer us, ffi::AnyBuffer prm,
                         ffi::Result<ffi::AnyBuffer> F, ffi::ThreadPool pool) {
  int64_t B, N;
  if (!batch_and_steps(xs, 13, &B, &N))
    return ffi::Error::InvalidArgument("rk4_jacobians: xs must be (..., N, 13)");
  const auto t = xs.element_type();
  for (auto e : {check(us, B * N * 4, t, "us"), check(prm, B * kParams, t, "params")})
    if (!e.success()) return e;
  switch (t) {
    case ffi::DataType::F64:
      jacobians<double>(pool, B, N, in<double>(xs), in<double>(us), in<double>(prm),
                        static_cast<double*>(F->untyped_data()));
      return ffi::Error::Success();
    case ffi::DataType::F32:
      jacobians<float>(pool, B, N, in<float>(xs), in<float>(us), in<float>(prm),
                       static_cast<float*>(F->untyped_data()));
      return ffi::Error::Success();
    default:
      return ffi::Error::InvalidArgument("rk4_jacobians: float32 or float64 only");
  }
}

ffi::Error RolloutImpl(ffi::AnyBuffer xb, ffi::AnyBuffer ub, ffi::AnyBuffer ks, ffi::AnyBuffer Ks,
                       ffi::AnyBuffer lo, ffi::AnyBuffer hi, ffi::AnyBuffer alpha,
                       ffi::AnyBuffer prm, ffi::Result<ffi::AnyBuffer> xs,
                       ffi::Result<ffi::AnyBuffer> us, ffi::ThreadPool pool) {
  int64_t B, N;
  if (!batch_and_steps(ub, 4, &B, &N))
    return ffi::Error::InvalidArgument("policy_rollout: us must be (..., N, 4)");
  const auto t = ub.element_type();
  for (auto e : {check(xb, B * (N + 1) * 13, t, "xs"), check(ks, B * N * 4, t, "ks"),
                 check(Ks, B * N * 4 * 13, t, "Ks"), check(lo, B * N * 4, t, "lower"),
                 check(hi, B * N * 4, t, "upper"), check(alpha, B, t, "alpha"),
                 check(prm, B * kParams, t, "params")})
    if (!e.success()) return e;
  switch (t) {
    case ffi::DataType::F64:
      policy_rollout<double>(pool, B, N, in<double>(xb), in<double>(ub), in<double>(ks), in<double>(Ks),
                             in<double>(lo), in<double>(hi), in<double>(alpha), in<double>(prm),
                             static_cast<double*>(xs->untyped_data()),
                             static_cast<double*>(us->untyped_data()));
      return ffi::Error::Success();
    case ffi::DataType::F32:
      policy_rollout<float>(pool, B, N, in<float>(xb), in<float>(ub), in<float>(ks), in<float>(Ks),
                            in<float>(lo), in<float>(hi), in<float>(alpha), in<float>(prm),
                            static_cast<float*>(xs->untyped_data()),
                            static_cast<float*>(us->untyped_data()));
      return ffi::Error::Success();
    default:
      return ffi::Error::InvalidArgument("policy_rollout: float32 or float64 only");
  }
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxRk4Jacobians, JacobiansImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()  // xs (N, 13)
                                  .Arg<ffi::AnyBuffer>()  // us (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // packed params (19,)
                                  .Ret<ffi::AnyBuffer>()  // F (N, 13, 17)
                                  .Ctx<ffi::ThreadPool>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxPolicyRollout, RolloutImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()  // xs (N + 1, 13), the reference path
                                  .Arg<ffi::AnyBuffer>()  // us (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // ks (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // Ks (N, 4, 13)
                                  .Arg<ffi::AnyBuffer>()  // lower (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // upper (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // alpha ()
                                  .Arg<ffi::AnyBuffer>()  // packed params (19,)
                                  .Ret<ffi::AnyBuffer>()  // xs (N + 1, 13)
                                  .Ret<ffi::AnyBuffer>()  // us (N, 4)
                                  .Ctx<ffi::ThreadPool>());
