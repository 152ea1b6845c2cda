// One whole Gauss-Newton iteration of the quadrotor OCP (quadjax/ocp.py) for any model, lane by
// lane on the thread pool: what ddp.BoxDDP.step computes with the native Jacobian, sweep and
// rollout kernels, without the XLA operations in between (the cost terms, the line search's cost
// evaluations and acceptance tests, the regularisation update, the selects). Per lane:
//
//   linearise   F_k = [f_x f_u] (the model's step Jacobian), and the Gauss-Newton cost terms of the
//               residual [e(x_k, xref_k), u_k - u_ref_k] (ocp._stage_residual): the identity in every
//               coordinate but the attitude error 1 - q' o q_ref, linear in q (ocp._stage_cost_derivatives)
//   sweep       (k, K, dv1, dv2) by riccati.h sweep_lane (box-DDP stage QPs)
//   line search the steps in order, each a closed-loop rollout (the model's) and its cost, the first
//               with  cost - cost_a >= armijo * -(a dv1 + a^2 dv2)  taken (BoxDDP.step's rule: the
//               full step first, then the first accepted of the others)
//   update      mu, convergence, stall and failure flags as BoxDDP.step.
//
// The model enters as a Lane type, built from one lane's packed parameters:
//
//   struct Lane {
//     static constexpr int kX, kU;  static constexpr int64_t kP;   // states, inputs, packed params
//     static constexpr int64_t kStages;  // jacobians takes stages in groups of kStages from its first
//     explicit Lane(const T* params);
//     void jacobians(int64_t N, const T* xs, const T* us, T* F) const;  // F (N, kX, kX + kU)
//     void rollout(int64_t N, const T* xs, const T* us, const T* ks, const T* Ks, const T* lo,
//                  const T* hi, T alpha, T* xo, T* uo) const;          // the DDP forward pass
//   };
//
// A stage's Jacobian must not depend on the range it is computed in, so long as the range starts
// at a multiple of kStages: for a single solve run_steps has another thread take the lane's
// Jacobians in blocks of stages (JacobianPipeline).
//
// ocp_step.cc instantiates it for the stock model (quadrotor.h), quadjax.generated_model for a
// generated one (generated_harness.h, which has this file pasted in). The state is the rigid
// body's 13 (p, q, v, w) followed by the model's extra states (ocp.state_error: plain
// differences). The arithmetic is the unfused iteration's but for the order of the cost sums
// (XLA reduces an array in its own order), so the results agree to round-off, not to the bit
// (tests/test_ocp_step.py). Every leading axis of the operands is a batch axis
// (vmap_method="broadcast_all"). Derivatives are not computed here: the Python wrapper
// differentiates the unfused iteration instead.

#ifndef QUADJAX_OCP_STEP_H_
#define QUADJAX_OCP_STEP_H_

#include <atomic>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#include "mpc/riccati.h"

namespace {

namespace ocp {

// the solver options, packed (ocp._fused_options)
enum { kArmijoOpt, kRtolOpt, kAtolOpt, kMuFactorOpt, kMuMinOpt, kMuMaxOpt, kStallOpt, kStepsOpt };
// the scalar outputs
enum { kCostOut, kMuOut, kPredOut, kStepNormOut, kDoneOut, kNonfiniteOut, kLsDeadOut, kItersOut,
       kScalarsOut };
constexpr int kBody = 13;  // the rigid body's states, first in every model's state

// e = [p - p_ref, 1 - q' o q_ref, v - v_ref, w - w_ref, extra - extra_ref] (ocp.state_error,
// rotations.identity_deviation), NX states
template <typename T, int NX>
inline void state_error(const T* x, const T* xr, T* e) {
  for (int i = 0; i < 3; ++i) e[i] = x[i] - xr[i];
  const T qw = x[3], qx = x[4], qy = x[5], qz = x[6];
  const T rw = xr[3], rx = xr[4], ry = xr[5], rz = xr[6];
  e[3] = T(1) - (qw * rw + ((qx * rx + qy * ry) + qz * rz));
  e[4] = -((qw * rx - rw * qx) + (qz * ry - qy * rz));
  e[5] = -((qw * ry - rw * qy) + (qx * rz - qz * rx));
  e[6] = -((qw * rz - rw * qz) + (qy * rx - qx * ry));
  for (int i = 7; i < NX; ++i) e[i] = x[i] - xr[i];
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
template <typename T, int NX, int NU>
struct StepWork {
  static constexpr int NZ = NX + NU;
  std::vector<T> F, lz, lzz, ks;  // the gains K go straight into the kernel's output
  Work<T> sweep;
  explicit StepWork(int64_t N)
      : F(N * NX * NZ), lz(N * NZ), lzz(N * NZ * NZ), ks(N * NU), sweep(NX, NU) {}
};

// This thread's scratch for horizon N, kept between calls: allocating (and zeroing) ~0.5 MB per
// block of lanes cost more than the copies it held. Every element is written before it is read,
// in the same places on every call of one (T, NX, NU), so reuse changes no result.
template <typename T, int NX, int NU>
StepWork<T, NX, NU>& thread_work(int64_t N) {
  thread_local std::unique_ptr<StepWork<T, NX, NU>> work;
  thread_local int64_t horizon = -1;
  if (horizon != N) {
    work = std::make_unique<StepWork<T, NX, NU>>(N);
    horizon = N;
  }
  return *work;
}

// sum_k (r_k' W_k r_k) + r_N' W_N r_N of a trajectory (ddp._total_cost of the OCP's residuals)
template <typename T, int NX, int NU>
T trajectory_cost(int64_t N, const T* xs, const T* us, const T* xref, const T* xrefN, const T* q,
                  const T* r, const T* uref, const T* qN) {
  T total = T(0), e[NX];
  for (int64_t k = 0; k < N; ++k) {
    state_error<T, NX>(xs + NX * k, xref + NX * k, e);
    T s = T(0);
    for (int i = 0; i < NX; ++i) s += q[NX * k + i] * e[i] * e[i];
    for (int j = 0; j < NU; ++j) {
      const T d = us[NU * k + j] - uref[NU * k + j];
      s += r[NU * k + j] * d * d;
    }
    total += s;
  }
  state_error<T, NX>(xs + NX * N, xrefN, e);
  T s = T(0);
  for (int i = 0; i < NX; ++i) s += qN[i] * e[i] * e[i];
  return total + s;
}

// Whether every x[i] is finite, as a loop of std::isfinite: the exponent bits tested (all ones is
// inf or NaN) and or-ed as integers, so the loop vectorises and has no branch.
template <typename T>
inline bool all_finite(const T* x, int64_t n) {
  using U = std::conditional_t<sizeof(T) == 8, uint64_t, uint32_t>;
  constexpr U kExp = sizeof(T) == 8 ? U(0x7ff0000000000000ull) : U(0x7f800000u);
  U bad = 0;
  for (int64_t i = 0; i < n; ++i) {
    U b;
    __builtin_memcpy(&b, x + i, sizeof(U));
    bad |= U((b & kExp) == kExp);
  }
  return bad == 0;
}

template <typename T, class Lane>
void step_lane(int64_t N, int iters, int nsteps, const T* x, const T* u, T cost, T mu,
               const T* Kold, const T* lo, const T* hi, const T* prm, const T* xref,
               const T* xrefN, const T* q, const T* r, const T* uref, const T* qN, const T* opts,
               T* xo, T* uo, T* Ko, T* out, StepWork<T, Lane::kX, Lane::kU>& w,
               const T* Fpre) {
  constexpr int NX = Lane::kX, NU = Lane::kU, NZ = NX + NU;
  const Lane lane(prm);
  const T* F = Fpre;
  T* lz = w.lz.data();
  T* lzz = w.lzz.data();
  T* ks = w.ks.data();
  T* Ks = Ko;  // the sweep writes its gains into the output (Kold is copied over them if not finite)
  // linearise (a single solve's Jacobians are in Fpre, w.F being filled by run_steps'
  // JacobianPipeline)
  if (F == nullptr) {
    lane.jacobians(N, x, u, w.F.data());
    F = w.F.data();
  }
  T e[NZ], wt[NZ], J[4][4];
  for (int64_t k = 0; k < N; ++k) {
    state_error<T, NX>(x + NX * k, xref + NX * k, e);
    for (int j = 0; j < NU; ++j) e[NX + j] = u[NU * k + j] - uref[NU * k + j];
    for (int i = 0; i < NX; ++i) wt[i] = q[NX * k + i];
    for (int j = 0; j < NU; ++j) wt[NX + j] = r[NU * k + j];
    attitude_jacobian(xref + NX * k, J);
    gauss_newton(e, wt, J, NZ, lz + NZ * k, lzz + NZ * NZ * k);
  }
  T VxN[NX], VxxN[NX * NX];
  state_error<T, NX>(x + NX * N, xrefN, e);
  attitude_jacobian(xrefN, J);
  gauss_newton(e, qN, J, NX, VxN, VxxN);
  // sweep
  T dv[2];
  sweep_lane<T, NX, NU>(static_cast<int>(N), NX, NU, F, lz, lzz, u, lo, hi, VxN, VxxN, mu, iters,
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
      lane.rollout(N, x, u, ks, Ks, lo, hi, alpha, xo, uo);
      const T c = trajectory_cost<T, NX, NU>(N, xo, uo, xref, xrefN, q, r, uref, qN);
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
    for (int64_t i = 0; i < (N + 1) * NX; ++i) xo[i] = x[i];
    for (int64_t i = 0; i < N * NU; ++i) uo[i] = u[i];
  }
  // max |ks| (NaN if any is NaN, as jnp.max) and finiteness of the step
  T kmax = -std::numeric_limits<T>::infinity();
  bool finite = std::isfinite(pred), nan = false;
  for (int64_t i = 0; i < N * NU; ++i) {
    const T a = std::fabs(ks[i]);
    finite = finite && std::isfinite(ks[i]);
    if (a != a) nan = true;
    else if (a > kmax) kmax = a;
  }
  if (nan) kmax = std::numeric_limits<T>::quiet_NaN();
  finite = finite && all_finite(Ks, N * NU * NX);
  const T mu_new = any_ok ? std::max(mu / opts[kMuFactorOpt], opts[kMuMinOpt])
                          : std::min(mu * opts[kMuFactorOpt], opts[kMuMaxOpt]);
  const bool stalled = !any_ok && (pred <= opts[kStallOpt] * std::fabs(cost));
  converged = converged || stalled;
  const bool ls_dead = !any_ok && !converged && (mu >= opts[kMuMaxOpt]);
  if (!finite)
    for (int64_t i = 0; i < N * NU * NX; ++i) Ko[i] = Kold[i];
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

// Stages per block of JacobianPipeline: 16 (~8 us of the 13-state model), rounded up to
// a multiple of Lane::kStages
template <class Lane>
constexpr int64_t stage_block() {
  return (16 + Lane::kStages - 1) / Lane::kStages * Lane::kStages;
}

// One lane's Jacobians for its sweep, made by another thread while this one takes the cost terms:
// blocks of stages (stage_block) claimed from the last down, the order the sweep reads them in,
// by a pool task and, when it has not got to the block the sweep needs (or never started: every
// pool thread busy), by the sweep's own thread, so nothing waits on a task that has not started.
// until(k) returns once stage k's block is written. Each stage is the same call as in step_lane.
template <typename T, class Lane>
class JacobianPipeline final : public StageReady {
  static constexpr int NX = Lane::kX, NU = Lane::kU, NZ = NX + NU;
  static constexpr int64_t kBlock = stage_block<Lane>();

  struct Shared {
    std::atomic<int64_t> next{0};  // blocks claimed, counted from the last
    std::unique_ptr<std::atomic<int>[]> done;
    int64_t N, blocks;
    const T *x, *u, *prm;
    T* F;
    // claims the next block and writes it; false when every block is claimed
    bool produce() {
      const int64_t c = next.fetch_add(1, std::memory_order_relaxed);
      if (c >= blocks) return false;
      const int64_t j = blocks - 1 - c, k0 = j * kBlock, n = std::min(kBlock, N - k0);
      const Lane lane(prm);
      lane.jacobians(n, x + k0 * NX, u + k0 * NU, F + k0 * NX * NZ);
      done[j].store(1, std::memory_order_release);
      return true;
    }
  };
  std::shared_ptr<Shared> s_;

 public:
  JacobianPipeline(ffi::ThreadPool& pool, int64_t N, const T* x, const T* u, const T* prm, T* F)
      : s_(std::make_shared<Shared>()) {
    Shared& s = *s_;
    s.N = N;
    s.blocks = (N + kBlock - 1) / kBlock;
    s.done.reset(new std::atomic<int>[s.blocks]);
    for (int64_t j = 0; j < s.blocks; ++j) s.done[j].store(0, std::memory_order_relaxed);
    s.x = x, s.u = u, s.prm = prm, s.F = F;
    auto shared = s_;  // a task that starts late finds every block claimed and returns
    pool.Schedule([shared]() { while (shared->produce()) {} });
  }
  void until(int k) const override {
    Shared& s = *s_;
    std::atomic<int>& d = s.done[k / kBlock];
    while (d.load(std::memory_order_acquire) == 0)
      if (!s.produce())
        while (d.load(std::memory_order_acquire) == 0) std::this_thread::yield();
  }
  // every block written (the sweep reads them all; this makes the kernel's exit not depend on it)
  void finish() const {
    for (int64_t j = 0; j < s_->blocks; ++j) until(static_cast<int>(j * kBlock));
  }
};

// stage_ready set for this thread while in scope
class StageReadyScope {
 public:
  explicit StageReadyScope(const StageReady* r) { stage_ready = r; }
  ~StageReadyScope() { stage_ready = nullptr; }
};

template <typename T, class Lane>
void run_steps(ffi::ThreadPool& pool, int64_t B, int64_t N, int iters, int nsteps, int nopts,
               const ffi::AnyBuffer* a, ffi::AnyBuffer* const* res) {
  constexpr int NX = Lane::kX, NU = Lane::kU;
  constexpr int64_t NP = Lane::kP;
  const T *x = data<T>(a[0]), *u = data<T>(a[1]), *cost = data<T>(a[2]), *mu = data<T>(a[3]);
  const T *K = data<T>(a[4]), *lo = data<T>(a[5]), *hi = data<T>(a[6]), *prm = data<T>(a[7]);
  const T *xref = data<T>(a[8]), *xrefN = data<T>(a[9]), *q = data<T>(a[10]);
  const T *r = data<T>(a[11]), *uref = data<T>(a[12]), *qN = data<T>(a[13]), *opts = data<T>(a[14]);
  T *xo = static_cast<T*>(res[0]->untyped_data()), *uo = static_cast<T*>(res[1]->untyped_data());
  T *Ko = static_cast<T*>(res[2]->untyped_data()), *out = static_cast<T*>(res[3]->untyped_data());
  const int64_t X = (N + 1) * NX, U = N * NU, KK = N * NU * NX;
  // A single solve: its Jacobians, a quarter of a lane's time, made on a pool thread while this one
  // takes the cost terms, and read by the sweep as they come (JacobianPipeline), into this
  // thread's scratch. A batch keeps every thread busy with lanes.
  if (B == 1 && pool.num_threads() > 0 && N >= 2 * stage_block<Lane>()) {
    StepWork<T, NX, NU>& w = thread_work<T, NX, NU>(N);
    const JacobianPipeline<T, Lane> pipe(pool, N, x, u, prm, w.F.data());
    {
      const StageReadyScope scope(&pipe);
      step_lane<T, Lane>(N, iters, nsteps, x, u, cost[0], mu[0], K, lo, hi, prm, xref, xrefN, q,
                         r, uref, qN, opts, xo, uo, Ko, out, w, w.F.data());
    }
    pipe.finish();
    return;
  }
  // one lane's iteration is ~0.2 ms (13 states, N = 100): a task from one lane on
  quadjax::parallel_for(pool, B, 1, [=](int64_t start, int64_t stop) {
    StepWork<T, NX, NU>& w = thread_work<T, NX, NU>(N);
    for (int64_t b = start; b < stop; ++b) {
      step_lane<T, Lane>(N, iters, nsteps, x + b * X, u + b * U, cost[b], mu[b], K + b * KK,
                         lo + b * U, hi + b * U, prm + b * NP, xref + b * N * NX, xrefN + b * NX,
                         q + b * N * NX, r + b * U, uref + b * U, qN + b * NX, opts + b * nopts,
                         xo + b * X, uo + b * U, Ko + b * KK, out + b * kScalarsOut, w,
                         nullptr);
    }
  });
}

// The FFI handler of a model's fused iteration: Lane64 / Lane32 the Lane types for float64 and
// float32 (void: that dtype is not built). The batch size and N come from us (..., N, m); every
// operand's size and dtype is checked.
template <class Lane64, class Lane32>
ffi::Error handler(ffi::AnyBuffer xs, ffi::AnyBuffer us, ffi::AnyBuffer cost, ffi::AnyBuffer mu,
                   ffi::AnyBuffer K, ffi::AnyBuffer lo, ffi::AnyBuffer hi, ffi::AnyBuffer prm,
                   ffi::AnyBuffer xref, ffi::AnyBuffer xrefN, ffi::AnyBuffer q, ffi::AnyBuffer r,
                   ffi::AnyBuffer uref, ffi::AnyBuffer qN, ffi::AnyBuffer opts,
                   ffi::Result<ffi::AnyBuffer> xo, ffi::Result<ffi::AnyBuffer> uo,
                   ffi::Result<ffi::AnyBuffer> Ko, ffi::Result<ffi::AnyBuffer> out,
                   int64_t boxqp_iters, int64_t nsteps, ffi::ThreadPool pool) {
  using Any = std::conditional_t<std::is_void_v<Lane64>, Lane32, Lane64>;
  constexpr int NX = Any::kX, NU = Any::kU;
  constexpr int64_t NP = Any::kP;
  const std::string who = "ocp_step";
  const auto d = us.dimensions();
  const int rank = static_cast<int>(d.size());
  if (rank < 2 || d[rank - 1] != NU)
    return ffi::Error::InvalidArgument(who + ": us must be (..., N, " + std::to_string(NU) + ")");
  int64_t B = 1;
  for (int i = 0; i < rank - 2; ++i) B *= d[i];
  const int64_t N = d[rank - 2];
  if (nsteps < 1) return ffi::Error::InvalidArgument(who + ": nsteps must be >= 1");
  const int64_t nopts = kStepsOpt + nsteps;
  const ffi::AnyBuffer ops[] = {xs, us, cost, mu, K, lo, hi, prm, xref, xrefN, q, r, uref, qN, opts};
  const int64_t counts[] = {(N + 1) * NX, N * NU, 1,  1,      N * NU * NX, N * NU, N * NU, NP,
                            N * NX,       NX,     N * NX, N * NU, N * NU,  NX,     nopts};
  const char* names[] = {"xs", "us", "cost", "mu", "K", "lower", "upper", "params", "xref",
                         "xref_terminal", "q", "r", "u_ref", "q_terminal", "options"};
  constexpr int kOperands = sizeof(names) / sizeof(names[0]);
  const auto t = us.element_type();
  for (int i = 0; i < kOperands; ++i) {
    if (static_cast<int64_t>(ops[i].element_count()) != B * counts[i])
      return ffi::Error::InvalidArgument(who + ": bad size of " + names[i]);
    if (ops[i].element_type() != t) return ffi::Error::InvalidArgument(who + ": dtype of " + names[i]);
  }
  const int iters = static_cast<int>(boxqp_iters), ns = static_cast<int>(nsteps);
  ffi::AnyBuffer* const res[] = {&*xo, &*uo, &*Ko, &*out};
  if constexpr (!std::is_void_v<Lane64>)
    if (t == ffi::DataType::F64) {
      run_steps<double, Lane64>(pool, B, N, iters, ns, static_cast<int>(nopts), ops, res);
      return ffi::Error::Success();
    }
  if constexpr (!std::is_void_v<Lane32>)
    if (t == ffi::DataType::F32) {
      run_steps<float, Lane32>(pool, B, N, iters, ns, static_cast<int>(nopts), ops, res);
      return ffi::Error::Success();
    }
  return ffi::Error::InvalidArgument(who + ": a dtype this kernel is not built for");
}

// The handler's binding, shared by every model's kernel.
inline auto binding() {
  return ffi::Ffi::Bind()
      .Arg<ffi::AnyBuffer>()  // xs (N + 1, n), the iterate
      .Arg<ffi::AnyBuffer>()  // us (N, m)
      .Arg<ffi::AnyBuffer>()  // cost ()
      .Arg<ffi::AnyBuffer>()  // mu ()
      .Arg<ffi::AnyBuffer>()  // K (N, m, n), the last gains
      .Arg<ffi::AnyBuffer>()  // lower (N, m)
      .Arg<ffi::AnyBuffer>()  // upper (N, m)
      .Arg<ffi::AnyBuffer>()  // packed params (kP,)
      .Arg<ffi::AnyBuffer>()  // xref (N, n), the stages'
      .Arg<ffi::AnyBuffer>()  // xref_terminal (n,)
      .Arg<ffi::AnyBuffer>()  // q (N, n)
      .Arg<ffi::AnyBuffer>()  // r (N, m)
      .Arg<ffi::AnyBuffer>()  // u_ref (N, m)
      .Arg<ffi::AnyBuffer>()  // q_terminal (n,)
      .Arg<ffi::AnyBuffer>()  // options (7 + nsteps,)
      .Ret<ffi::AnyBuffer>()  // xs (N + 1, n), the new iterate
      .Ret<ffi::AnyBuffer>()  // us (N, m)
      .Ret<ffi::AnyBuffer>()  // K (N, m, n)
      .Ret<ffi::AnyBuffer>()  // scalars (8,)
      .Attr<int64_t>("boxqp_iters")
      .Attr<int64_t>("nsteps")
      .Ctx<ffi::ThreadPool>();
}

}  // namespace ocp

}  // namespace

#endif  // QUADJAX_OCP_STEP_H_
