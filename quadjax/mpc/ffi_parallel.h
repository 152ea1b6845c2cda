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

// One compiled body per translation unit, whatever calls it. With -march=native the compiler fuses
// a product and a sum into an FMA where it sees both, and what it sees depends on what it has
// inlined, which depends on the caller (the size of the surrounding function, the other call sites
// in the file). A function marked QUADJAX_PINNED is never inlined, and one marked QUADJAX_INLINED
// always is, so the arithmetic of the step Jacobian, the rollout and the sweep is compiled the same
// in the split kernels (quadrotor.cc, riccati.cc) and the fused iteration (ocp_step.cc): the two
// paths give the same bits (tests/test_ocp_step.py, benchmarks/check_fused.py). With -mtune=znver*
// GCC also leaves an accumulation that runs around a loop unfused (--param avoid-fma-max-bits=256)
// while it fuses the same chain fully unrolled, so unrolling decides bits too. Any function whose
// inlining is left to the compiler can change its arithmetic when the rest of its translation unit
// grows: benchmarks/check_codegen.py lists the functions whose instructions changed.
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
