// The quadrotor model's RK4 step, step Jacobian and feedback rollout (templates shared by the
// FFI handlers of quadrotor.cc and the fused OCP iteration of ocp_step.cc); see quadrotor.cc.

#ifndef QUADJAX_QUADROTOR_H_
#define QUADJAX_QUADROTOR_H_

#include <cmath>
#include <cstdint>
#include <string>

#include "mpc/ffi_parallel.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int kTangents = 16;  // 10 states (q, v, w) + 4 thrusts + 2 padding
constexpr int kParams = 19;

template <typename T>
struct Params {
  T m, g, cd, J[3], P[12], ts;
  explicit Params(const T* p) : m(p[0]), g(p[1]), cd(p[2]), ts(p[18]) {
    for (int i = 0; i < 3; ++i) J[i] = p[3 + i];
    for (int i = 0; i < 12; ++i) P[i] = p[6 + i];
  }
};

// The vector field on r = [q(4), v(3), w(3)] (the position does not enter). Inlined where it is
// called directly (the RK4 steps of the rollouts), one out-of-line call in the step Jacobian
// (field_call): each call site's inlining fixed, so its arithmetic does not depend on how much else
// the translation unit holds (see ffi_parallel.h).
template <typename T>
QUADJAX_INLINED void field(const T* r, const T* u, const Params<T>& p, T* dr) {
  const T &qw = r[0], &qx = r[1], &qy = r[2], &qz = r[3];
  const T &wx = r[7], &wy = r[8], &wz = r[9];
  // third column of R(q) (quaternion.quat_to_rotmat)
  const T c0 = T(2) * (qx * qz + qw * qy);
  const T c1 = T(2) * (qy * qz - qw * qx);
  const T c2 = qw * qw - qx * qx - qy * qy + qz * qz;
  const T thrust = (u[0] + u[1]) + (u[2] + u[3]);
  const T tm = thrust / p.m;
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
  const T jx = p.J[0] * wx, jy = p.J[1] * wy, jz = p.J[2] * wz;
  const T cr[3] = {wy * jz - wz * jy, wz * jx - wx * jz, wx * jy - wy * jx};
  for (int i = 0; i < 3; ++i) {
    const T tau = ((p.P[4 * i] * u[0] + p.P[4 * i + 1] * u[1]) + p.P[4 * i + 2] * u[2]) +
                  p.P[4 * i + 3] * u[3];
    dr[7 + i] = (tau - cr[i]) / p.J[i];
  }
}

template <typename T>
QUADJAX_PINNED void field_call(const T* r, const T* u, const Params<T>& p, T* dr) {
  field(r, u, p, dr);
}

// One RK4 step: (p, r) -> (pn, rn); quaternion renormalised.
template <typename T>
QUADJAX_INLINED void rk4(const T* p, const T* r, const T* u, const Params<T>& prm, T* pn, T* rn) {
  const T h = prm.ts, h2 = T(0.5) * prm.ts, h6 = prm.ts / T(6);
  T k1[10], k2[10], k3[10], k4[10], y[10];
  field(r, u, prm, k1);
  for (int i = 0; i < 10; ++i) y[i] = r[i] + h2 * k1[i];
  field(y, u, prm, k2);
  const T v2[3] = {y[4], y[5], y[6]};
  for (int i = 0; i < 10; ++i) y[i] = r[i] + h2 * k2[i];
  field(y, u, prm, k3);
  const T v3[3] = {y[4], y[5], y[6]};
  for (int i = 0; i < 10; ++i) y[i] = r[i] + h * k3[i];
  field(y, u, prm, k4);
  for (int i = 0; i < 3; ++i)
    pn[i] = p[i] + h6 * (((r[4 + i] + T(2) * v2[i]) + T(2) * v3[i]) + y[4 + i]);
  for (int i = 0; i < 10; ++i) rn[i] = r[i] + h6 * (((k1[i] + T(2) * k2[i]) + T(2) * k3[i]) + k4[i]);
  const T nrm = std::sqrt((rn[0] * rn[0] + rn[1] * rn[1]) + (rn[2] * rn[2] + rn[3] * rn[3]));
  for (int i = 0; i < 4; ++i) rn[i] = rn[i] / nrm;
}

template <typename T>
QUADJAX_INLINED void step_values(const T* x, const T* u, const Params<T>& prm, T* xn) {
  rk4(x, x + 3, u, prm, xn, xn + 3);
}

// Tangent rows: K = A(y) Y + B(y) E, the continuous Jacobian of the field at y (sparse, written
// out) applied to the 16-wide tangent rows Y (d y / d[q, v, w, u] of the RK4 stage point); E is
// the thrust tangent (columns 10..13). Sized 16 so the row loops vectorise.
template <typename T>
QUADJAX_INLINED void field_tangents(const T* y, const T* u, const Params<T>& p,
                                    const T (*__restrict Y)[kTangents],
                                    T (*__restrict K)[kTangents]) {
  const T qw = y[0], qx = y[1], qy = y[2], qz = y[3];
  const T wx = y[7], wy = y[8], wz = y[9];
  const T tm = ((u[0] + u[1]) + (u[2] + u[3])) / p.m, dm = p.cd / p.m;
  const T c[3] = {T(2) * (qx * qz + qw * qy), T(2) * (qy * qz - qw * qx),
                  qw * qw - qx * qx - qy * qy + qz * qz};
  const T a0 = p.J[2] - p.J[1], a1 = p.J[0] - p.J[2], a2 = p.J[1] - p.J[0];
  const T h = T(0.5), t2 = T(2) * tm;
  const T iJ0 = -a0 / p.J[0], iJ1 = -a1 / p.J[1], iJ2 = -a2 / p.J[2];
#pragma GCC ivdep
  for (int t = 0; t < kTangents; ++t) {
    const T q0 = Y[0][t], q1 = Y[1][t], q2 = Y[2][t], q3 = Y[3][t];
    const T w0 = Y[7][t], w1 = Y[8][t], w2 = Y[9][t];
    K[0][t] = -h * (wx * q1 + wy * q2 + wz * q3 + qx * w0 + qy * w1 + qz * w2);
    K[1][t] = h * (wx * q0 + wz * q2 - wy * q3 + qw * w0 - qz * w1 + qy * w2);
    K[2][t] = h * (wy * q0 - wz * q1 + wx * q3 + qz * w0 + qw * w1 - qx * w2);
    K[3][t] = h * (wz * q0 + wy * q1 - wx * q2 - qy * w0 + qx * w1 + qw * w2);
    K[4][t] = t2 * (qy * q0 + qz * q1 + qw * q2 + qx * q3) - dm * Y[4][t];
    K[5][t] = t2 * (-qx * q0 - qw * q1 + qz * q2 + qy * q3) - dm * Y[5][t];
    K[6][t] = t2 * (qw * q0 - qx * q1 - qy * q2 + qz * q3) - dm * Y[6][t];
    K[7][t] = iJ0 * (wz * w1 + wy * w2);
    K[8][t] = iJ1 * (wz * w0 + wx * w2);
    K[9][t] = iJ2 * (wy * w0 + wx * w1);
  }
  for (int j = 0; j < 4; ++j) {  // thrust columns: d(sum T)/dT_j = 1, d tau / dT_j = P[:, j]
    for (int i = 0; i < 3; ++i) K[4 + i][10 + j] += c[i] / p.m;
    for (int i = 0; i < 3; ++i) K[7 + i][10 + j] += p.P[4 * i + j] / p.J[i];
  }
}

// The next RK4 stage point y = r + c k and its tangent rows Y = D + c K.
template <typename T>
QUADJAX_INLINED void stage_point(const T* r, const T* k, const T (*D)[kTangents], const T (*K)[kTangents],
                        T c, T* y, T (*Y)[kTangents]) {
  for (int i = 0; i < 10; ++i) {
    y[i] = r[i] + c * k[i];
    for (int t = 0; t < kTangents; ++t) Y[i][t] = D[i][t] + c * K[i][t];
  }
}

// F = [df/dx df/du] (13 x 17, row-major) of one step, by the chain rule through the RK4 stages.
template <typename T>
QUADJAX_PINNED void step_jacobian(const T* x, const T* u, const Params<T>& prm, T* F) {
  const T h = prm.ts, h2 = T(0.5) * prm.ts, h6 = prm.ts / T(6);
  const T* r = x + 3;
  alignas(64) T D[10][kTangents] = {}, Y[10][kTangents], K1[10][kTangents], K2[10][kTangents],
                K3[10][kTangents], K4[10][kTangents], V2[3][kTangents], V3[3][kTangents];
  for (int i = 0; i < 10; ++i) D[i][i] = T(1);
  T k1[10], k2[10], k3[10], k4[10], y[10], rn[10];
  field_call(r, u, prm, k1);
  field_tangents(r, u, prm, D, K1);
  stage_point(r, k1, D, K1, h2, y, Y);
  field_call(y, u, prm, k2);
  field_tangents(y, u, prm, Y, K2);
  for (int i = 0; i < 3; ++i)
    for (int t = 0; t < kTangents; ++t) V2[i][t] = Y[4 + i][t];
  stage_point(r, k2, D, K2, h2, y, Y);
  field_call(y, u, prm, k3);
  field_tangents(y, u, prm, Y, K3);
  for (int i = 0; i < 3; ++i)
    for (int t = 0; t < kTangents; ++t) V3[i][t] = Y[4 + i][t];
  stage_point(r, k3, D, K3, h, y, Y);
  field_call(y, u, prm, k4);
  field_tangents(y, u, prm, Y, K4);
  // position rows: h/6 (v1 + 2 v2 + 2 v3 + v4), v_i the stage velocities
  for (int i = 0; i < 3; ++i) {
    T* row = F + 17 * i;
    for (int j = 0; j < 3; ++j) row[j] = (i == j) ? T(1) : T(0);
    for (int t = 0; t < 14; ++t)
      row[3 + t] = h6 * (((D[4 + i][t] + T(2) * V2[i][t]) + T(2) * V3[i][t]) + Y[4 + i][t]);
  }
  // the other rows before renormalisation, into K1
  for (int i = 0; i < 10; ++i) {
    rn[i] = r[i] + h6 * (((k1[i] + T(2) * k2[i]) + T(2) * k3[i]) + k4[i]);
    for (int t = 0; t < kTangents; ++t)
      K1[i][t] = D[i][t] + h6 * (((K1[i][t] + T(2) * K2[i][t]) + T(2) * K3[i][t]) + K4[i][t]);
  }
  // q / |q|: d = (dq - qn (qn . dq)) / |q|
  const T nrm = std::sqrt((rn[0] * rn[0] + rn[1] * rn[1]) + (rn[2] * rn[2] + rn[3] * rn[3]));
  T qn[4];
  for (int i = 0; i < 4; ++i) qn[i] = rn[i] / nrm;
  for (int t = 0; t < kTangents; ++t) {
    const T dot = (qn[0] * K1[0][t] + qn[1] * K1[1][t]) + (qn[2] * K1[2][t] + qn[3] * K1[3][t]);
    for (int i = 0; i < 4; ++i) K1[i][t] = (K1[i][t] - qn[i] * dot) / nrm;
  }
  for (int i = 0; i < 10; ++i) {
    T* row = F + 17 * (3 + i);
    for (int j = 0; j < 3; ++j) row[j] = T(0);
    for (int t = 0; t < 14; ++t) row[3 + t] = K1[i][t];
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
QUADJAX_PINNED void rollout_lane(int64_t b, int64_t N, const T* xb, const T* ub, const T* ks,
                                 const T* Ks, const T* lo, const T* hi, const T* alpha,
                                 const T* prm, T* xs, T* us) {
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

}  // namespace

#endif  // QUADJAX_QUADROTOR_H_
