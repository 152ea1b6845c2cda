// The fused Gauss-Newton iteration of the quadrotor OCP (quadjax/ocp_step.h) on the stock
// 13-state model (quadrotor.h): the XLA FFI handler QuadjaxOcpStep, float64 and float32.

#include "ocp_step.h"
#include "quadrotor.h"

namespace {

// The stock model's lane: its step Jacobian and feedback rollout (quadrotor.h).
template <typename T>
struct StockLane {
  static constexpr int kX = 13, kU = 4;
  static constexpr int64_t kP = kParams;
  static constexpr int64_t kStages = 1;  // step_jacobian, one stage at a time
  const T* prm;
  Params<T> p;
  explicit StockLane(const T* prm) : prm(prm), p(prm) {}
  void jacobians(int64_t N, const T* xs, const T* us, T* F) const {
    for (int64_t k = 0; k < N; ++k) step_jacobian(xs + kX * k, us + kU * k, p, F + kX * (kX + kU) * k);
  }
  void rollout(int64_t N, const T* xs, const T* us, const T* ks, const T* Ks, const T* lo,
               const T* hi, T alpha, T* xo, T* uo) const {
    rollout_lane<T>(0, N, xs, us, ks, Ks, lo, hi, &alpha, prm, xo, uo);
  }
};

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(QuadjaxOcpStep, (ocp::handler<StockLane<double>, StockLane<float>>),
                              ocp::binding());
