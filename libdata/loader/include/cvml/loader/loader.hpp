#pragma once
// The multi-process shared-memory data loader (plain C++; train/ wraps its batches as tensors).
//
// Processes. The Loader forks `workers` processes in its constructor -- before the dataset's
// prepare(), so no GDAL/PROJ handle or thread pool of the parent is ever inherited (construct the
// loader before the trainer starts LibTorch's threads; --verbose logs the threads that exist at
// the fork: OpenBLAS's own pool, started when it is loaded, is fork-safe). Each worker dies with
// the parent (PR_SET_PDEATHSIG) and ignores
// SIGINT/SIGTERM (the parent decides when to stop). Batches are written into fixed slots of one
// anonymous shared mapping (memfd_create: no name in /dev/shm, so nothing can outlive the
// processes); commands and results travel over one pipe pair per worker, so a dead worker is seen
// at once as end-of-file and reported as cvml::Error naming the worker and the sample it was on.
// A worker is one core's worth: it runs OpenCV on one thread (cv::setNumThreads(1)), so a
// dataset's OpenCV calls do not start a pool per worker; with workers = 0 the caller's setting holds.
//
// Order and randomness. Epoch e visits the samples in the permutation shuffle(0..n-1) drawn from
// Pcg32::forKey(seed, kEpochKey + e) (identity without shuffle), cut into batches of batch_size
// (the last partial batch dropped with drop_last); with world_size > 1, rank r takes the
// permutation's elements r, r + world_size, ... of its first floor(n / world_size) * world_size
// (every rank the same count). Each sample's randomness comes from (seed, epoch, index) only
// (SampleContext), so the batch stream is byte-identical whatever the number of workers.
// Each batch goes to the least busy worker; each worker has up to `prefetch` batches in flight,
// and dispatch runs on into the next epoch, so the pipeline does not drain at epoch ends.
//
// Zero copy. A Batch's fields point into its slot; the slot is reused only when the last copy of
// the Batch (and of anything holding its lease, e.g. torch tensors) is gone.
//
// Errors. A failed sample (without skip_bad), a dead or silent worker: next() throws cvml::Error
// naming the worker, the sample and the cause; the loader is then unusable (destroy it).

#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "cvml/loader/dataset.hpp"

namespace cvml::loader {

inline constexpr std::uint64_t kEpochKey = 0xE90C000000000000ULL;

struct LoaderOptions {
  int workers = 2;          // worker processes; 0 = the same code in this process (debugging, tests)
  int batch_size = 8;       // samples per batch
  int prefetch = 2;         // batches in flight per worker (>= 1)
  int extra_slots = 2;      // slots beyond workers * prefetch: batches the trainer may hold at once
  bool shuffle = true;      // permute the samples every epoch
  bool drop_last = true;    // drop the last partial batch of an epoch
  std::uint64_t seed = 42;  // order and per-sample randomness
  int rank = 0;             // distributed training: this process's rank in [0, world_size)
  int world_size = 1;
  bool skip_bad = false;          // a sample that throws is replaced (the next index that loads), counted
  double worker_timeout_s = 300;  // a worker silent this long with work in flight is an error (0 = wait forever)
  void check() const;             // throws cvml::Error("loader", ...) naming the violated constraint
};

// Where a stream stands: the next batch next() returns. Saved in checkpoints; a Loader resumed at
// it (start(position)) returns the same batches as the uninterrupted stream from there on.
struct Position {
  std::uint64_t epoch = 0;
  std::uint64_t batch = 0;
};

class Loader;

// One batch: per field, `size` samples contiguous in shared memory ([size, shape...]).
class Batch {
 public:
  std::uint64_t epoch = 0, index = 0;  // which batch of which epoch
  int size = 0;                        // samples (== batch_size unless the last without drop_last)
  const std::vector<FieldSpec>* fields = nullptr;
  std::vector<void*> data;            // per field
  std::vector<std::int64_t> samples;  // the dataset indices, in batch order
  std::shared_ptr<void> lease;        // the slot returns to the loader when the last copy dies

  std::size_t fieldIndex(const std::string& name) const;  // throws for an unknown name
  template <typename T>
  const T* as(const std::string& name) const {
    return static_cast<const T*>(data[fieldIndex(name)]);
  }
};

struct LoaderStats {
  std::size_t skipped = 0;       // samples replaced under skip_bad (so far, all epochs)
  double wait_seconds = 0;       // time next() spent waiting for workers
  std::size_t batches = 0;       // batches returned
  std::size_t shared_bytes = 0;  // slots + the dataset's shared blob
};

class Loader {
 public:
  Loader(std::shared_ptr<Dataset> dataset, const LoaderOptions& options);
  ~Loader();  // stops and reaps the workers
  Loader(const Loader&) = delete;
  Loader& operator=(const Loader&) = delete;

  std::size_t batchesPerEpoch() const;
  const std::vector<FieldSpec>& fields() const;
  const LoaderOptions& options() const;

  // Starts (or restarts) the stream at `from`; batches of a previous epoch still in flight are
  // discarded. Implicit at {0, 0} on the first next().
  void start(Position from);
  // The next batch of the current epoch; nullopt at its end (then start({epoch + 1, 0})).
  std::optional<Batch> next();
  Position position() const;

  LoaderStats stats() const;
  // The shared slot region (for zero-copy checks).
  const std::uint8_t* regionBegin() const;
  const std::uint8_t* regionEnd() const;
  // The workers' process ids (empty with workers = 0).
  std::vector<int> workerPids() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// The sample indices of batch `batch` of `epoch` (the rule above); for tests and tools.
std::vector<std::int64_t> batchIndices(std::size_t dataset_size, const LoaderOptions& options, std::uint64_t epoch,
                                       std::uint64_t batch);

}  // namespace cvml::loader
