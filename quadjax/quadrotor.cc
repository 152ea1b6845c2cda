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

#include <string>

#include "quadrotor.h"

namespace {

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

template <typename T>
ffi::Error run_rollout(ffi::ThreadPool& pool, int64_t B, int64_t N, const ffi::AnyBuffer& xb,
                       const ffi::AnyBuffer& ub, const ffi::AnyBuffer& ks,
                       const ffi::AnyBuffer& Ks, const ffi::AnyBuffer& lo,
                       const ffi::AnyBuffer& hi, const ffi::AnyBuffer& alpha,
                       const ffi::AnyBuffer& prm, ffi::AnyBuffer& xs, ffi::AnyBuffer& us) {
  policy_rollout<T>(pool, B, N, in<T>(xb), in<T>(ub), in<T>(ks), in<T>(Ks), in<T>(lo), in<T>(hi),
                    in<T>(alpha), in<T>(prm), static_cast<T*>(xs.untyped_data()),
                    static_cast<T*>(us.untyped_data()));
  return ffi::Error::Success();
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
      return run_rollout<double>(pool, B, N, xb, ub, ks, Ks, lo, hi, alpha, prm, *xs, *us);
    case ffi::DataType::F32:
      return run_rollout<float>(pool, B, N, xb, ub, ks, Ks, lo, hi, alpha, prm, *xs, *us);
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
