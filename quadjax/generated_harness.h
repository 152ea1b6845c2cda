// The XLA FFI handlers of a generated model kernel (quadjax/generated_model.py).
//
// Not a standalone header: quadjax.generated_model pastes it into each generated source behind
// quadjax/mpc/ffi_parallel.h, the model's generated code, quadjax/mpc/riccati.h,
// quadjax/ocp_step.h and quadjax/model_handlers.h (their local includes dropped). The generated code defines in an anonymous
// namespace:
//
//   using T = double;  (or float: one library per dtype)
//   constexpr int64_t kStates, kInputs, kParams;  constexpr ffi::DataType kType;
//   void step(const T* x, const T* u, const T* p, T* xn);  (model.step: RK4 or the model's own)
//   void jacobian(const T* x, const T* u, const T* p, T* F);  (F = [f_x f_u], kStates rows)
//   constexpr int kW; V, VM (codegen.VECTOR_PRELUDE); constexpr bool kVectorJacobian;
//   void jacobian_v(const V* X, const V* U, const V* P, V* F);  (kW stages in SIMD lanes)
//
// p is the model's packed runtime inputs (its array fields, the QuadParams leaves, ts; kParams
// values per lane). The handlers are the templates the stock quadrotor.cc and ocp_step.cc use,
// for any size: the step Jacobians of every stage of every lane and the DDP forward pass
// (feedback policy, box clipping, step) of model_handlers.h, and the fused Gauss-Newton iteration
// of the OCP (ocp_step.h).
// Every leading axis of the operands is a batch axis (vmap_method="broadcast_all").

namespace {

constexpr int64_t kCols = kStates + kInputs;

// kW stages s0 .. s0 + kW - 1 at once: their operands gathered into SIMD lanes, F scattered back.
void jacobians_simd(int64_t s0, int64_t N, const T* xs, const T* us, const T* prm, T* F) {
  alignas(64) V X[kStates], U[kInputs], P[kParams], J[kStates * kCols];
  for (int l = 0; l < kW; ++l) {
    const int64_t s = s0 + l;
    for (int64_t i = 0; i < kStates; ++i) X[i][l] = xs[kStates * s + i];
    for (int64_t i = 0; i < kInputs; ++i) U[i][l] = us[kInputs * s + i];
    const T* p = prm + (s / N) * kParams;
    for (int64_t i = 0; i < kParams; ++i) P[i][l] = p[i];
  }
  jacobian_v(X, U, P, J);
  for (int l = 0; l < kW; ++l) {
    T* out = F + kStates * kCols * (s0 + l);
    for (int64_t i = 0; i < kStates * kCols; ++i) out[i] = J[i][l];
  }
}

void all_jacobians(ffi::ThreadPool& pool, int64_t B, int64_t N, const T* xs, const T* us,
                   const T* prm, T* F) {
  quadjax::parallel_for(pool, B * N, 64, [=](int64_t start, int64_t stop) {
    int64_t s = start;
    if constexpr (kVectorJacobian)
      for (; s + kW <= stop; s += kW) jacobians_simd(s, N, xs, us, prm, F);
    for (; s < stop; ++s)
      jacobian(xs + kStates * s, us + kInputs * s, prm + (s / N) * kParams, F + kStates * kCols * s);
  });
}

// x_{k+1} = step(x_k, clip(ub_k + alpha k_k + K_k (x_k - xb_k), lo_k, hi_k)), x_0 = xb_0.
void rollout_lane(int64_t b, int64_t N, const T* xb, const T* ub, const T* ks, const T* Ks,
                  const T* lo, const T* hi, const T* alpha, const T* prm, T* xs, T* us) {
  const T* p = prm + b * kParams;
  const T a = alpha[b];
  const T* xb_b = xb + b * (N + 1) * kStates;
  T* xs_b = xs + b * (N + 1) * kStates;
  for (int64_t i = 0; i < kStates; ++i) xs_b[i] = xb_b[i];
  for (int64_t k = 0; k < N; ++k) {
    const int64_t s = b * N + k;
    const T* x = xs_b + kStates * k;
    T dx[kStates];
    for (int64_t i = 0; i < kStates; ++i) dx[i] = x[i] - xb_b[kStates * k + i];
    T* u = us + kInputs * s;
    for (int64_t j = 0; j < kInputs; ++j) {
      const T* Kj = Ks + (kInputs * s + j) * kStates;
      T fb = T(0);
      for (int64_t i = 0; i < kStates; ++i) fb += Kj[i] * dx[i];
      T v = (ub[kInputs * s + j] + a * ks[kInputs * s + j]) + fb;
      v = std::fmax(v, lo[kInputs * s + j]);
      u[j] = std::fmin(v, hi[kInputs * s + j]);
    }
    step(x, u, p, xs_b + kStates * (k + 1));
  }
}

// The model's kernels (model_handlers.h): the Jacobians and the forward pass above.
struct GeneratedKernels {
  using T = ::T;
  static constexpr int64_t kX = kStates, kU = kInputs, kP = kParams;
  static constexpr const char* kName = "generated";
  static void jacobians(ffi::ThreadPool& pool, int64_t B, int64_t N, const T* xs, const T* us,
                        const T* prm, T* F) {
    all_jacobians(pool, B, N, xs, us, prm, F);
  }
  static void rollout(ffi::ThreadPool& pool, int64_t B, int64_t N, const T* xb, const T* ub,
                      const T* ks, const T* Ks, const T* lo, const T* hi, const T* alpha,
                      const T* prm, T* xs, T* us) {
    quadjax::parallel_for(pool, B, 4, [=](int64_t start, int64_t stop) {
      for (int64_t b = start; b < stop; ++b)
        rollout_lane(b, N, xb, ub, ks, Ks, lo, hi, alpha, prm, xs, us);
    });
  }
};

// The model's lane of the fused iteration (ocp_step.h): the Jacobians kW stages at a time where
// they vectorise, then one by one, and the forward pass above.
struct GeneratedLane {
  static constexpr int kX = static_cast<int>(kStates), kU = static_cast<int>(kInputs);
  static constexpr int64_t kP = kParams;
  static constexpr int64_t kStages = kVectorJacobian ? kW : 1;  // jacobians_simd's groups
  const T* p;
  explicit GeneratedLane(const T* prm) : p(prm) {}
  void jacobians(int64_t N, const T* xs, const T* us, T* F) const {
    int64_t k = 0;
    if constexpr (kVectorJacobian)
      for (; k + kW <= N; k += kW) jacobians_simd(k, N, xs, us, p, F);
    for (; k < N; ++k) jacobian(xs + kStates * k, us + kInputs * k, p, F + kStates * kCols * k);
  }
  void rollout(int64_t N, const T* xs, const T* us, const T* ks, const T* Ks, const T* lo,
               const T* hi, T alpha, T* xo, T* uo) const {
    rollout_lane(0, N, xs, us, ks, Ks, lo, hi, &alpha, p, xo, uo);
  }
};

using GeneratedLane64 = std::conditional_t<std::is_same_v<T, double>, GeneratedLane, void>;
using GeneratedLane32 = std::conditional_t<std::is_same_v<T, float>, GeneratedLane, void>;
using GeneratedKernels64 = std::conditional_t<std::is_same_v<T, double>, GeneratedKernels, void>;
using GeneratedKernels32 = std::conditional_t<std::is_same_v<T, float>, GeneratedKernels, void>;

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxGeneratedOcpStep,
                              (ocp::handler<GeneratedLane64, GeneratedLane32>), ocp::binding());

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxGeneratedJacobians,
                              (model_ffi::jacobians<GeneratedKernels64, GeneratedKernels32>),
                              model_ffi::jacobians_binding());

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxGeneratedRollout,
                              (model_ffi::rollout<GeneratedKernels64, GeneratedKernels32>),
                              model_ffi::rollout_binding());
