// One whole Gauss-Newton iteration of the quadrotor OCP (quadjax/ocp.py on the stock model) as one
// XLA FFI handler for the CPU: what ddp.BoxDDP.step computes with the native Jacobian, sweep and
// rollout kernels, without the XLA operations in between (the cost terms, the line search's cost
// evaluations and acceptance tests, the regularisation update, the selects), lane by lane on the
// thread pool. Per lane:
//
//   linearise   F_k = [f_x f_u] (quadrotor.h step_jacobian), and the Gauss-Newton cost terms of the
//               residual [e(x_k, xref_k), u_k - u_ref_k] (ocp._stage_residual): the identity in every
//               coordinate but the attitude error 1 - q' o q_ref, linear in q (ocp._stage_cost_derivatives)
//   sweep       (k, K, dv1, dv2) by riccati.h sweep_lane (box-DDP stage QPs)
//   line search the steps in order, each a closed-loop rollout (quadrotor.h rollout_lane) and its cost,
//               the first with  cost - cost_a >= armijo * -(a dv1 + a^2 dv2)  taken (BoxDDP.step's rule:
//               the full step first, then the first accepted of the others)
//   update      mu, convergence, stall and failure flags as BoxDDP.step.
//
// The arithmetic is the same as the unfused iteration's but for the order of the cost sums (XLA
// reduces an array in its own order), so the results agree to round-off, not to the bit
// (tests/test_ocp_step.py). Every leading axis of the operands is a batch axis
// (vmap_method="broadcast_all"). Derivatives are not computed here: the Python wrapper
// differentiates the unfused iteration instead.

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "mpc/riccati.h"
#include "quadrotor.h"

namespace {

constexpr int kX = 13, kU = 4, kZ = 17;
// the solver options, packed (ocp._fused_options)
enum { kArmijoOpt, kRtolOpt, kAtolOpt, kMuFactorOpt, kMuMinOpt, kMuMaxOpt, kStallOpt, kStepsOpt };
// the scalar outputs
enum { kCostOut, kMuOut, kPredOut, kStepNormOut, kDoneOut, kNonfiniteOut, kLsDeadOut, kItersOut,
       kScalarsOut };

// e = [p - p_ref, 1 - q' o q_ref, v - v_ref, w - w_ref] (ocp.state_error, rotations.identity_deviation)
template <typename T>
inline void state_error(const T* x, const T* xr, T* e) {
  for (int i = 0; i < 3; ++i) e[i] = x[i] - xr[i];
  const T qw = x[3], qx = x[4], qy = x[5], qz = x[6];
  const T rw = xr[3], rx = xr[4], ry = xr[5], rz = xr[6];
  e[3] = T(1) - (qw * rw + ((qx * rx + qy * ry) + qz * rz));
  e[4] = -((qw * rx - rw * qx) + (qz * ry - qy * rz));
  e[5] = -((qw * ry - rw * qy) + (qx * rz - qz * rx));
  e[6] = -((qw * rz - rw * qz) + (qy * rx - qx * ry));
  for (int i = 7; i < kX; ++i) e[i] = x[i] - xr[i];
}

// J = d e[3:7] / d q (constant in q): -(the matrix of q -> q' o q_ref)
template <typename T>
inline void attitude_jacobian(const T* xr, T (*J)[4]) {
  const T rw = xr[3], rx = xr[4], ry = xr[5], rz = xr[6];
  const T M[4][4] = {{rw, rx, ry, rz}, {rx, -rw, rz, -ry}, {ry, -rz, -rw, rx}, {rz, ry, -rx, -rw}};
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) J[i][j] = -M[i][j];
}

// Gauss-Newton gradient g = R' W r and Hessian H = R' W R (nz x nz) of the residual r with weights
// w, R the identity but the attitude block J (rows and columns 3..6).
template <typename T>
inline void gauss_newton(const T* r, const T* w, const T (*J)[4], int nz, T* g, T* H) {
  for (int i = 0; i < nz; ++i) g[i] = w[i] * r[i];
  T wr[4];
  for (int i = 0; i < 4; ++i) wr[i] = g[3 + i];
  for (int j = 0; j < 4; ++j) {
    T s = T(0);
    for (int i = 0; i < 4; ++i) s += J[i][j] * wr[i];
    g[3 + j] = s;
  }
  for (int i = 0; i < nz * nz; ++i) H[i] = T(0);
  for (int i = 0; i < nz; ++i) H[i * nz + i] = w[i];
  for (int a = 0; a < 4; ++a)
    for (int b = 0; b < 4; ++b) {
      T s = T(0);
      for (int i = 0; i < 4; ++i) s += J[i][a] * (w[3 + i] * J[i][b]);
      H[(3 + a) * nz + 3 + b] = s;
    }
}

// Scratch of one thread, sized once per call.
template <typename T>
struct StepWork {
  std::vector<T> F, lz, lzz, ks, Ks;
  Work<T> sweep;
  explicit StepWork(int64_t N)
      : F(N * kX * kZ), lz(N * kZ), lzz(N * kZ * kZ), ks(N * kU), Ks(N * kU * kX), sweep(kX, kU) {}
};

// sum_k (r_k' W_k r_k) + r_N' W_N r_N of a trajectory (ddp._total_cost of the OCP's residuals)
template <typename T>
T trajectory_cost(int64_t N, const T* xs, const T* us, const T* xref, const T* xrefN, const T* q,
                  const T* r, const T* uref, const T* qN) {
  T total = T(0), e[kX];
  for (int64_t k = 0; k < N; ++k) {
    state_error(xs + kX * k, xref + kX * k, e);
    T s = T(0);
    for (int i = 0; i < kX; ++i) s += q[kX * k + i] * e[i] * e[i];
    for (int j = 0; j < kU; ++j) {
      const T d = us[kU * k + j] - uref[kU * k + j];
      s += r[kU * k + j] * d * d;
    }
    total += s;
  }
  state_error(xs + kX * N, xrefN, e);
  T s = T(0);
  for (int i = 0; i < kX; ++i) s += qN[i] * e[i] * e[i];
  return total + s;
}

template <typename T>
void step_lane(int64_t N, int iters, int nsteps, const T* x, const T* u, T cost, T mu,
               const T* Kold, const T* lo, const T* hi, const T* prm, const T* xref,
               const T* xrefN, const T* q, const T* r, const T* uref, const T* qN, const T* opts,
               T* xo, T* uo, T* Ko, T* out, StepWork<T>& w) {
  const Params<T> p(prm);
  T* F = w.F.data();
  T* lz = w.lz.data();
  T* lzz = w.lzz.data();
  T* ks = w.ks.data();
  T* Ks = w.Ks.data();
  // linearise
  T e[kZ], wt[kZ], J[4][4];
  for (int64_t k = 0; k < N; ++k) {
    const T* xk = x + kX * k;
    step_jacobian(xk, u + kU * k, p, F + kX * kZ * k);
    state_error(xk, xref + kX * k, e);
    for (int j = 0; j < kU; ++j) e[kX + j] = u[kU * k + j] - uref[kU * k + j];
    for (int i = 0; i < kX; ++i) wt[i] = q[kX * k + i];
    for (int j = 0; j < kU; ++j) wt[kX + j] = r[kU * k + j];
    attitude_jacobian(xref + kX * k, J);
    gauss_newton(e, wt, J, kZ, lz + kZ * k, lzz + kZ * kZ * k);
  }
  T VxN[kX], VxxN[kX * kX];
  state_error(x + kX * N, xrefN, e);
  attitude_jacobian(xrefN, J);
  gauss_newton(e, qN, J, kX, VxN, VxxN);
  // sweep
  T dv[2];
  sweep_lane<T, kX, kU>(static_cast<int>(N), kX, kU, F, lz, lzz, u, lo, hi, VxN, VxxN, mu, iters,
                        ks, Ks, dv, w.sweep);
  const T dv1 = dv[0], dv2 = dv[1];
  const T pred = -(dv1 + dv2);
  bool converged = pred <= opts[kRtolOpt] * std::fabs(cost) + opts[kAtolOpt];
  // line search
  const T* steps = opts + kStepsOpt;
  bool any_ok = converged;
  int idx = 0;
  T cost_a = cost;
  if (!converged) {
    for (int s = 0; s < nsteps; ++s) {
      const T alpha = steps[s];
      rollout_lane<T>(0, N, x, u, ks, Ks, lo, hi, &alpha, prm, xo, uo);
      const T c = trajectory_cost(N, xo, uo, xref, xrefN, q, r, uref, qN);
      const T expected = -(alpha * dv1 + alpha * alpha * dv2);
      if (std::isfinite(c) && (cost - c >= opts[kArmijoOpt] * expected)) {
        any_ok = true;
        idx = s;
        cost_a = c;
        break;
      }
    }
    if (!any_ok) idx = nsteps > 1 ? 1 : 0;  // BoxDDP.step's index when nothing is accepted
  }
  const bool take = any_ok && !converged;
  if (!take) {
    for (int64_t i = 0; i < (N + 1) * kX; ++i) xo[i] = x[i];
    for (int64_t i = 0; i < N * kU; ++i) uo[i] = u[i];
  }
  // max |ks| (NaN if any is NaN, as jnp.max) and finiteness of the step
  T kmax = -std::numeric_limits<T>::infinity();
  bool finite = std::isfinite(pred), nan = false;
  for (int64_t i = 0; i < N * kU; ++i) {
    const T a = std::fabs(ks[i]);
    finite = finite && std::isfinite(ks[i]);
    if (a != a) nan = true;
    else if (a > kmax) kmax = a;
  }
  if (nan) kmax = std::numeric_limits<T>::quiet_NaN();
  for (int64_t i = 0; i < N * kU * kX; ++i) finite = finite && std::isfinite(Ks[i]);
  const T mu_new = any_ok ? std::max(mu / opts[kMuFactorOpt], opts[kMuMinOpt])
                          : std::min(mu * opts[kMuFactorOpt], opts[kMuMaxOpt]);
  const bool stalled = !any_ok && (pred <= opts[kStallOpt] * std::fabs(cost));
  converged = converged || stalled;
  const bool ls_dead = !any_ok && !converged && (mu >= opts[kMuMaxOpt]);
  const T* Ksrc = finite ? Ks : Kold;
  for (int64_t i = 0; i < N * kU * kX; ++i) Ko[i] = Ksrc[i];
  out[kCostOut] = take ? cost_a : cost;
  out[kMuOut] = mu_new;
  out[kPredOut] = pred;
  out[kStepNormOut] = take ? steps[idx] * kmax : T(0);
  out[kDoneOut] = (!finite || converged || ls_dead) ? T(1) : T(0);
  out[kNonfiniteOut] = finite ? T(0) : T(1);
  out[kLsDeadOut] = ls_dead ? T(1) : T(0);
  out[kItersOut] = converged ? T(0) : T(1);
}

template <typename T>
const T* data(const ffi::AnyBuffer& b) {
  return static_cast<const T*>(b.untyped_data());
}

template <typename T>
ffi::Error run_steps(ffi::ThreadPool& pool, int64_t B, int64_t N, int iters, int nsteps, int nopts,
                     const ffi::AnyBuffer* a, ffi::AnyBuffer* const* res) {
  const T *x = data<T>(a[0]), *u = data<T>(a[1]), *cost = data<T>(a[2]), *mu = data<T>(a[3]);
  const T *K = data<T>(a[4]), *lo = data<T>(a[5]), *hi = data<T>(a[6]), *prm = data<T>(a[7]);
  const T *xref = data<T>(a[8]), *xrefN = data<T>(a[9]), *q = data<T>(a[10]);
  const T *r = data<T>(a[11]), *uref = data<T>(a[12]), *qN = data<T>(a[13]), *opts = data<T>(a[14]);
  T *xo = static_cast<T*>(res[0]->untyped_data()), *uo = static_cast<T*>(res[1]->untyped_data());
  T *Ko = static_cast<T*>(res[2]->untyped_data()), *out = static_cast<T*>(res[3]->untyped_data());
  // one lane's iteration is ~0.2 ms: a task from one lane on
  quadjax::parallel_for(pool, B, 1, [=](int64_t start, int64_t stop) {
    StepWork<T> w(N);
    for (int64_t b = start; b < stop; ++b) {
      const int64_t X = (N + 1) * kX, U = N * kU, KK = N * kU * kX;
      step_lane<T>(N, iters, nsteps, x + b * X, u + b * U, cost[b], mu[b], K + b * KK, lo + b * U,
                   hi + b * U, prm + b * kParams, xref + b * N * kX, xrefN + b * kX,
                   q + b * N * kX, r + b * U, uref + b * U, qN + b * kX, opts + b * nopts,
                   xo + b * X, uo + b * U, Ko + b * KK, out + b * kScalarsOut, w);
    }
  });
  return ffi::Error::Success();
}

ffi::Error OcpStepImpl(ffi::AnyBuffer xs, ffi::AnyBuffer us, ffi::AnyBuffer cost, ffi::AnyBuffer mu,
                       ffi::AnyBuffer K, ffi::AnyBuffer lo, ffi::AnyBuffer hi, ffi::AnyBuffer prm,
                       ffi::AnyBuffer xref, ffi::AnyBuffer xrefN, ffi::AnyBuffer q,
                       ffi::AnyBuffer r, ffi::AnyBuffer uref, ffi::AnyBuffer qN, ffi::AnyBuffer opts, ffi::Result<ffi::AnyBuffer> xo,
                       ffi::Result<ffi::AnyBuffer> uo, ffi::Result<ffi::AnyBuffer> Ko,
                       ffi::Result<ffi::AnyBuffer> out, int64_t boxqp_iters, int64_t nsteps,
                       ffi::ThreadPool pool) {
  const auto d = us.dimensions();
  const int rank = static_cast<int>(d.size());
  if (rank < 2 || d[rank - 1] != kU)
    return ffi::Error::InvalidArgument("ocp_step: us must be (..., N, 4)");
  int64_t B = 1;
  for (int i = 0; i < rank - 2; ++i) B *= d[i];
  const int64_t N = d[rank - 2];
  const int64_t nopts = kStepsOpt + nsteps;
  if (nsteps < 1) return ffi::Error::InvalidArgument("ocp_step: nsteps must be >= 1");
  const ffi::AnyBuffer ops[] = {xs, us, cost, mu, K, lo, hi, prm, xref, xrefN, q, r, uref, qN, opts};
  const int64_t counts[] = {(N + 1) * kX, N * kU, 1,  1,      N * kU * kX, N * kU, N * kU, kParams,
                            N * kX,       kX,     N * kX, N * kU, N * kU,  kX,     nopts};
  const char* names[] = {"xs", "us", "cost", "mu", "K", "lower", "upper", "params", "xref",
                         "xref_terminal", "q", "r", "u_ref", "q_terminal", "options"};
  constexpr int kOperands = sizeof(names) / sizeof(names[0]);
  const auto t = us.element_type();
  for (int i = 0; i < kOperands; ++i) {
    if (static_cast<int64_t>(ops[i].element_count()) != B * counts[i])
      return ffi::Error::InvalidArgument(std::string("ocp_step: bad size of ") + names[i]);
    if (ops[i].element_type() != t)
      return ffi::Error::InvalidArgument(std::string("ocp_step: dtype of ") + names[i]);
  }
  const int iters = static_cast<int>(boxqp_iters), ns = static_cast<int>(nsteps);
  ffi::AnyBuffer* const res[] = {&*xo, &*uo, &*Ko, &*out};
  switch (t) {
    case ffi::DataType::F64:
      return run_steps<double>(pool, B, N, iters, ns, static_cast<int>(nopts), ops, res);
    case ffi::DataType::F32:
      return run_steps<float>(pool, B, N, iters, ns, static_cast<int>(nopts), ops, res);
    default:
      return ffi::Error::InvalidArgument("ocp_step: float32 or float64 only");
  }
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxOcpStep, OcpStepImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()  // xs (N + 1, 13), the iterate
                                  .Arg<ffi::AnyBuffer>()  // us (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // cost ()
                                  .Arg<ffi::AnyBuffer>()  // mu ()
                                  .Arg<ffi::AnyBuffer>()  // K (N, 4, 13), the last gains
                                  .Arg<ffi::AnyBuffer>()  // lower (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // upper (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // packed params (19,)
                                  .Arg<ffi::AnyBuffer>()  // xref (N, 13), the stages'
                                  .Arg<ffi::AnyBuffer>()  // xref_terminal (13,)
                                  .Arg<ffi::AnyBuffer>()  // q (N, 13)
                                  .Arg<ffi::AnyBuffer>()  // r (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // u_ref (N, 4)
                                  .Arg<ffi::AnyBuffer>()  // q_terminal (13,)
                                  .Arg<ffi::AnyBuffer>()  // options (7 + nsteps,)
                                  .Ret<ffi::AnyBuffer>()  // xs (N + 1, 13), the new iterate
                                  .Ret<ffi::AnyBuffer>()  // us (N, 4)
                                  .Ret<ffi::AnyBuffer>()  // K (N, 4, 13)
                                  .Ret<ffi::AnyBuffer>()  // scalars (8,)
                                  .Attr<int64_t>("boxqp_iters")
                                  .Attr<int64_t>("nsteps")
                                  .Ctx<ffi::ThreadPool>());
