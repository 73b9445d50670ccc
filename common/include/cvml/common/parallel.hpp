#pragma once
// The one parallel runtime of cvml: loops over indices on a few threads, with one error policy.
//
// parallelFor(n, threads, fn): fn(index, worker) for every index in [0, n), on
// parallelWorkers(n, threads) threads of which the caller's is worker 0 (so `threads` = 1 runs
// everything inline, in order). Indices are handed out in increasing order from one shared
// counter (dynamic balancing; which worker gets which index is not deterministic, so a result
// must not depend on it -- per-worker state, indexed by `worker`, is scratch only).
// Errors: the first exception thrown by any fn wins. Once it is thrown no further index is
// started (calls already running finish), and when every thread has stopped it is rethrown on the
// caller's thread unchanged (same type, same message). Later exceptions are dropped.
// Progress: when given, add() once per index that returned normally (Progress is thread-safe).
// parallelForRanges(n, chunks, threads, fn): [0, n) cut into `chunks` contiguous ranges,
// chunk c = [n c / chunks, n (c + 1) / chunks) -- the same cut for any thread count -- and
// fn(begin, end, worker) for each non-empty one, with parallelFor's rules.

#include <cstddef>
#include <functional>

namespace cvml {

class Progress;

// The number of threads parallelFor uses: max(1, min(threads, n)).
int parallelWorkers(std::size_t n, int threads);

void parallelFor(std::size_t n, int threads, const std::function<void(std::size_t index, int worker)>& fn,
                 Progress* progress = nullptr);
// The same, for loops without per-worker state.
void parallelFor(std::size_t n, int threads, const std::function<void(std::size_t index)>& fn,
                 Progress* progress = nullptr);

void parallelForRanges(std::size_t n, std::size_t chunks, int threads,
                       const std::function<void(std::size_t begin, std::size_t end, int worker)>& fn);

}  // namespace cvml
