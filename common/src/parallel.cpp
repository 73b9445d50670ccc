#include "cvml/common/parallel.hpp"

#include <algorithm>
#include <atomic>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

#include "cvml/common/progress.hpp"

namespace cvml {

int parallelWorkers(std::size_t n, int threads) {
  return static_cast<int>(
      std::max<std::size_t>(1, std::min<std::size_t>(n, static_cast<std::size_t>(std::max(1, threads)))));
}

void parallelFor(std::size_t n, int threads, const std::function<void(std::size_t, int)>& fn, Progress* progress) {
  if (n == 0) return;
  std::atomic<std::size_t> next{0};
  std::atomic<bool> failed{false};
  std::exception_ptr error;
  std::mutex error_mutex;
  const auto worker = [&](int w) {
    while (!failed.load(std::memory_order_acquire)) {
      const std::size_t i = next.fetch_add(1, std::memory_order_relaxed);
      if (i >= n) return;
      try {
        fn(i, w);
      } catch (...) {
        std::lock_guard<std::mutex> lock(error_mutex);
        if (!error) error = std::current_exception();
        failed.store(true, std::memory_order_release);
        return;
      }
      if (progress) progress->add();
    }
  };
  const int t = parallelWorkers(n, threads);
  std::vector<std::thread> pool;
  pool.reserve(static_cast<std::size_t>(t - 1));
  try {
    for (int k = 1; k < t; ++k) pool.emplace_back(worker, k);
  } catch (...) {  // a thread that cannot start: stop the others, then report it
    failed = true;
    for (auto& th : pool) th.join();
    throw;
  }
  worker(0);
  for (auto& th : pool) th.join();
  if (error) std::rethrow_exception(error);
}

void parallelFor(std::size_t n, int threads, const std::function<void(std::size_t)>& fn, Progress* progress) {
  parallelFor(
      n, threads, [&fn](std::size_t i, int) { fn(i); }, progress);
}

void parallelForRanges(std::size_t n, std::size_t chunks, int threads,
                       const std::function<void(std::size_t, std::size_t, int)>& fn) {
  if (n == 0) return;
  chunks = std::max<std::size_t>(1, std::min(chunks, n));
  parallelFor(chunks, threads, [&](std::size_t c, int w) {
    const std::size_t b = n * c / chunks, e = n * (c + 1) / chunks;
    if (b < e) fn(b, e, w);
  });
}

}  // namespace cvml
