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
// numbers to round-off. Jacobians are forward mode by the chain rule through the RK4 stages: the
// field's Jacobian at each stage point (sparse, written out in field_tangents) is applied to the
// 16-wide tangent rows of that point with respect to the ten non-position states and the four
// thrusts (two padding lanes, so the row loops vectorise; 1.5x a dual-number version of the same
// arithmetic in a C++ harness). The vector field does not depend on the position, whose columns of
// the step Jacobian are [I_3; 0]. Every leading axis of
// the operands is a batch axis (vmap_method="broadcast_all"). Derivatives of these results are not
// computed here: the Python wrappers differentiate the JAX reference instead.

#include "model_handlers.h"
#include "quadrotor.h"

namespace {

// The stock model's kernels in one dtype (model_handlers.h): quadrotor.h's templates.
template <typename TT>
struct StockKernels {
  using T = TT;
  static constexpr int64_t kX = 13, kU = 4, kP = kParams;
  static constexpr const char* kName = "quadrotor";
  static void jacobians(ffi::ThreadPool& pool, int64_t B, int64_t N, const T* xs, const T* us,
                        const T* prm, T* F) {
    ::jacobians<T>(pool, B, N, xs, us, prm, F);
  }
  static void rollout(ffi::ThreadPool& pool, int64_t B, int64_t N, const T* xb, const T* ub,
                      const T* ks, const T* Ks, const T* lo, const T* hi, const T* alpha,
                      const T* prm, T* xs, T* us) {
    policy_rollout<T>(pool, B, N, xb, ub, ks, Ks, lo, hi, alpha, prm, xs, us);
  }
};

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxRk4Jacobians,
                              (model_ffi::jacobians<StockKernels<double>, StockKernels<float>>),
                              model_ffi::jacobians_binding());

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxPolicyRollout,
                              (model_ffi::rollout<StockKernels<double>, StockKernels<float>>),
                              model_ffi::rollout_binding());
