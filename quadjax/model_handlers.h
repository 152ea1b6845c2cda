// The XLA FFI handlers of a model's stand-alone kernels, one template for the stock quadrotor
// (quadrotor.cc) and every generated model (generated_harness.h): the step Jacobians of every
// stage of every lane, and the DDP forward pass (feedback policy, box clipping, step). The fused
// iteration's handler is ocp_step.h's, on the same pattern.
//
// A model's kernels in one dtype are a struct K with
//
//   using T = double;  (or float)
//   static constexpr int64_t kX, kU, kP;  (states, inputs, packed parameters per lane)
//   static constexpr const char* kName;  (what an error message calls the kernel)
//   static void jacobians(ffi::ThreadPool&, int64_t B, int64_t N, const T* xs, const T* us,
//                         const T* prm, T* F);  (F (B, N, kX, kX + kU))
//   static void rollout(ffi::ThreadPool&, int64_t B, int64_t N, const T* xb, const T* ub,
//                       const T* ks, const T* Ks, const T* lo, const T* hi, const T* alpha,
//                       const T* prm, T* xs, T* us);
//
// and a library's handlers are jacobians<K64, K32> and rollout<K64, K32> (void for a dtype the
// library is not built for). Only the checks of the operands and the dtype's dispatch are here:
// the arithmetic stays the model's, so the numbers do not depend on this file. Every leading axis
// of the operands is a batch axis (vmap_method="broadcast_all").

#ifndef QUADJAX_MODEL_HANDLERS_H_
#define QUADJAX_MODEL_HANDLERS_H_

#include <cstdint>
#include <string>
#include <type_traits>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

namespace model_ffi {

// The first of K64, K32 that exists: the sizes, which both dtypes share.
template <class K64, class K32>
using Sizes = std::conditional_t<std::is_void_v<K64>, K32, K64>;

inline ffi::Error check(const ffi::AnyBuffer& b, int64_t count, ffi::DataType t,
                        const std::string& who, const char* what) {
  if (static_cast<int64_t>(b.element_count()) != count)
    return ffi::Error::InvalidArgument(who + ": bad size of " + what);
  if (b.element_type() != t) return ffi::Error::InvalidArgument(who + ": dtype of " + what);
  return ffi::Error::Success();
}

// The batch size (product of the leading axes) and N of an operand (..., N, last).
inline bool batch_and_steps(const ffi::AnyBuffer& b, int64_t last, int64_t* B, int64_t* N) {
  const auto d = b.dimensions();
  const int r = static_cast<int>(d.size());
  if (r < 2 || d[r - 1] != last) return false;
  *B = 1;
  for (int i = 0; i < r - 2; ++i) *B *= d[i];
  *N = d[r - 2];
  return true;
}

template <typename T>
const T* in(const ffi::AnyBuffer& b) {
  return static_cast<const T*>(b.untyped_data());
}

template <typename T>
T* out(ffi::AnyBuffer& b) {
  return static_cast<T*>(b.untyped_data());
}

template <class K64, class K32>
ffi::Error jacobians(ffi::AnyBuffer xs, ffi::AnyBuffer us, ffi::AnyBuffer prm,
                     ffi::Result<ffi::AnyBuffer> F, ffi::ThreadPool pool) {
  using S = Sizes<K64, K32>;
  const std::string who = std::string(S::kName) + " jacobians";
  int64_t B, N;
  if (!batch_and_steps(xs, S::kX, &B, &N))
    return ffi::Error::InvalidArgument(who + ": xs must be (..., N, " + std::to_string(S::kX) +
                                       ")");
  const auto t = xs.element_type();
  for (auto e : {check(us, B * N * S::kU, t, who, "us"), check(prm, B * S::kP, t, who, "params")})
    if (!e.success()) return e;
  if constexpr (!std::is_void_v<K64>)
    if (t == ffi::DataType::F64) {
      K64::jacobians(pool, B, N, in<double>(xs), in<double>(us), in<double>(prm), out<double>(*F));
      return ffi::Error::Success();
    }
  if constexpr (!std::is_void_v<K32>)
    if (t == ffi::DataType::F32) {
      K32::jacobians(pool, B, N, in<float>(xs), in<float>(us), in<float>(prm), out<float>(*F));
      return ffi::Error::Success();
    }
  return ffi::Error::InvalidArgument(who + ": a dtype this kernel is not built for");
}

template <class K, typename T = typename K::T>
void run_rollout(ffi::ThreadPool& pool, int64_t B, int64_t N, const ffi::AnyBuffer* ops,
                 ffi::AnyBuffer& xs, ffi::AnyBuffer& us) {
  K::rollout(pool, B, N, in<T>(ops[0]), in<T>(ops[1]), in<T>(ops[2]), in<T>(ops[3]),
             in<T>(ops[4]), in<T>(ops[5]), in<T>(ops[6]), in<T>(ops[7]), out<T>(xs), out<T>(us));
}

template <class K64, class K32>
ffi::Error rollout(ffi::AnyBuffer xb, ffi::AnyBuffer ub, ffi::AnyBuffer ks, ffi::AnyBuffer Ks,
                   ffi::AnyBuffer lo, ffi::AnyBuffer hi, ffi::AnyBuffer alpha, ffi::AnyBuffer prm,
                   ffi::Result<ffi::AnyBuffer> xs, ffi::Result<ffi::AnyBuffer> us,
                   ffi::ThreadPool pool) {
  using S = Sizes<K64, K32>;
  const std::string who = std::string(S::kName) + " rollout";
  int64_t B, N;
  if (!batch_and_steps(ub, S::kU, &B, &N))
    return ffi::Error::InvalidArgument(who + ": us must be (..., N, " + std::to_string(S::kU) +
                                       ")");
  const auto t = ub.element_type();
  const int64_t nx = S::kX, nu = S::kU;
  for (auto e : {check(xb, B * (N + 1) * nx, t, who, "xs"), check(ks, B * N * nu, t, who, "ks"),
                 check(Ks, B * N * nu * nx, t, who, "Ks"), check(lo, B * N * nu, t, who, "lower"),
                 check(hi, B * N * nu, t, who, "upper"), check(alpha, B, t, who, "alpha"),
                 check(prm, B * S::kP, t, who, "params")})
    if (!e.success()) return e;
  const ffi::AnyBuffer ops[] = {xb, ub, ks, Ks, lo, hi, alpha, prm};
  if constexpr (!std::is_void_v<K64>)
    if (t == ffi::DataType::F64) {
      run_rollout<K64>(pool, B, N, ops, *xs, *us);
      return ffi::Error::Success();
    }
  if constexpr (!std::is_void_v<K32>)
    if (t == ffi::DataType::F32) {
      run_rollout<K32>(pool, B, N, ops, *xs, *us);
      return ffi::Error::Success();
    }
  return ffi::Error::InvalidArgument(who + ": a dtype this kernel is not built for");
}

// The handlers' bindings, shared by every model's library.
inline auto jacobians_binding() {
  return ffi::Ffi::Bind()
      .Arg<ffi::AnyBuffer>()  // xs (N, n)
      .Arg<ffi::AnyBuffer>()  // us (N, m)
      .Arg<ffi::AnyBuffer>()  // packed parameters (kP,)
      .Ret<ffi::AnyBuffer>()  // F (N, n, n + m)
      .Ctx<ffi::ThreadPool>();
}

inline auto rollout_binding() {
  return ffi::Ffi::Bind()
      .Arg<ffi::AnyBuffer>()  // xs (N + 1, n), the reference path
      .Arg<ffi::AnyBuffer>()  // us (N, m)
      .Arg<ffi::AnyBuffer>()  // ks (N, m)
      .Arg<ffi::AnyBuffer>()  // Ks (N, m, n)
      .Arg<ffi::AnyBuffer>()  // lower (N, m)
      .Arg<ffi::AnyBuffer>()  // upper (N, m)
      .Arg<ffi::AnyBuffer>()  // alpha ()
      .Arg<ffi::AnyBuffer>()  // packed parameters (kP,)
      .Ret<ffi::AnyBuffer>()  // xs (N + 1, n)
      .Ret<ffi::AnyBuffer>()  // us (N, m)
      .Ctx<ffi::ThreadPool>();
}

}  // namespace model_ffi

}  // namespace

#endif  // QUADJAX_MODEL_HANDLERS_H_
