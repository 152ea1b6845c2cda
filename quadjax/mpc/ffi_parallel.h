// Lane-parallel loops for the quadjax FFI kernels, on XLA's intra-op CPU thread pool.
//
// parallel_for(pool, total, min_per_task, fn) runs fn(start, stop) over blocks covering [0, total)
// on the calling thread and up to pool.num_threads() pool tasks. Work is claimed from a shared atomic counter, so the
// caller never waits on a task that has not started (no deadlock when every pool thread is itself
// inside a kernel: the caller then simply does all the work), and tasks that start after the last
// item is claimed return at once. The shared state is reference-counted, so such late tasks never
// touch the caller's stack. Lanes are independent, so the results do not depend on the schedule.

#ifndef QUADJAX_FFI_PARALLEL_H_
#define QUADJAX_FFI_PARALLEL_H_

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <memory>
#include <thread>

#include "xla/ffi/api/ffi.h"

// The floating-point contract (docs/development.md, "The kernels' floating-point contract"): every
// kernel is compiled with -ffp-contract=off (quadjax/mpc/native.py, FP_CONTRACT_FLAGS), so each
// multiply and each add is rounded on its own, as written, on every CPU and whatever the compiler
// inlines, unrolls or vectorises; an FMA exists only where the source writes std::fma. Without the
// rule, -march=native let the compiler fuse a product and a sum where it saw both, and what it saw
// depended on the CPU model (-mtune=znver* leaves an accumulation around a loop unfused that it
// fuses unrolled), on the inlining and on the rest of the translation unit: the per-lane and the
// block kernel, or one CPU and another, gave different bits. The witness below is compiled into
// every library: NativeLibrary refuses a library whose witness fuses (tests/test_native.py).
extern "C" __attribute__((used, visibility("default"))) inline double quadjax_fp_contract_witness(
    double x, double y, double z) {
  return x * y + z;  // rounded twice under the contract; once if the compiler fused it
}

// QUADJAX_PINNED (never inlined) and QUADJAX_INLINED (always) keep one compiled body of the step
// Jacobian, the rollout and the sweep in the split kernels (quadrotor.cc, riccati.cc) and the
// fused iteration (ocp_step.cc). Under the contract the bits no longer depend on it; the
// instruction schedule (and so the timings benchmarks/check_codegen.py compares) still does.
#define QUADJAX_PINNED __attribute__((noinline))
#define QUADJAX_INLINED __attribute__((always_inline)) inline

namespace quadjax {

template <typename Fn>
void parallel_for(xla::ffi::ThreadPool& pool, int64_t total, int64_t min_per_task, Fn fn) {
  const int64_t helpers =
      std::min<int64_t>(pool.num_threads(), total / std::max<int64_t>(min_per_task, 1) - 1);
  if (helpers <= 0) {
    fn(int64_t(0), total);
    return;
  }
  struct Shared {
    std::atomic<int64_t> next{0};
    std::atomic<int64_t> done{0};
  };
  auto shared = std::make_shared<Shared>();
  // items are claimed in blocks, so a lane's neighbours stay on one thread
  const int64_t block = std::max<int64_t>(1, total / (8 * (helpers + 1)));
  auto work = [shared, fn, total, block]() {
    for (;;) {
      const int64_t start = shared->next.fetch_add(block, std::memory_order_relaxed);
      if (start >= total) return;
      const int64_t stop = std::min(total, start + block);
      fn(start, stop);
      shared->done.fetch_add(stop - start, std::memory_order_release);
    }
  };
  for (int64_t t = 0; t < helpers; ++t) pool.Schedule(decltype(work)(work));  // a copy each
  work();
  while (shared->done.load(std::memory_order_acquire) < total) std::this_thread::yield();
}

}  // namespace quadjax

#endif  // QUADJAX_FFI_PARALLEL_H_
