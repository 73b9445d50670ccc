#include "cvml/loader/loader.hpp"

#include <dirent.h>
#include <fcntl.h>
#include <malloc.h>
#include <poll.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <fstream>
#include <map>
#include <mutex>
#include <numeric>
#include <opencv2/core/utility.hpp>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"

namespace cvml::loader {

// ---------------------------------------------------------------- fields, context

std::size_t dtypeBytes(DType t) {
  switch (t) {
    case DType::kUInt8:
      return 1;
    case DType::kFloat32:
      return 4;
    case DType::kInt64:
      return 8;
  }
  return 0;
}
const char* dtypeName(DType t) {
  switch (t) {
    case DType::kUInt8:
      return "uint8";
    case DType::kFloat32:
      return "float32";
    case DType::kInt64:
      return "int64";
  }
  return "?";
}
std::size_t FieldSpec::elements() const {
  std::size_t n = 1;
  for (auto d : shape) n *= static_cast<std::size_t>(d);
  return n;
}
Pcg32 SampleContext::rng() const {
  return Pcg32::forKey(SplitMix64::mix(seed ^ SplitMix64::mix(epoch + 0x51ED)), index);
}

SubsetDataset::SubsetDataset(std::shared_ptr<Dataset> base, std::vector<std::size_t> indices)
    : base_(std::move(base)), indices_(std::move(indices)) {
  if (!base_) throw Error("loader", "subset of no dataset");
  const std::size_t n = base_->size();
  for (std::size_t i : indices_)
    if (i >= n)
      throw Error("loader",
                  "subset index " + std::to_string(i) + " is outside the dataset's " + std::to_string(n) + " samples");
}

void SubsetDataset::sample(const SampleContext& ctx, const SampleOut& out) {
  SampleContext c = ctx;
  c.index = indices_.at(ctx.index);
  base_->sample(c, out);
}

std::size_t Batch::fieldIndex(const std::string& name) const {
  for (std::size_t i = 0; i < fields->size(); ++i)
    if ((*fields)[i].name == name) return i;
  throw Error("loader", "batch has no field '" + name + "'");
}

void LoaderOptions::check() const {
  if (workers < 0 || workers > 256) throw Error("loader", "workers must be within 0 .. 256");
  if (batch_size < 1) throw Error("loader", "batch_size must be >= 1");
  if (prefetch < 1) throw Error("loader", "prefetch must be >= 1");
  if (extra_slots < 1) throw Error("loader", "extra_slots must be >= 1");
  if (world_size < 1 || rank < 0 || rank >= world_size)
    throw Error("loader", "rank must be within [0, world_size) and world_size >= 1");
  if (!(worker_timeout_s >= 0)) throw Error("loader", "worker_timeout_s must be >= 0");
}

namespace {

std::vector<std::int64_t> epochOrder(std::size_t n, const LoaderOptions& o, std::uint64_t epoch) {
  std::vector<std::int64_t> perm(n);
  std::iota(perm.begin(), perm.end(), 0);
  if (o.shuffle) Pcg32::forKey(o.seed, kEpochKey + epoch).shuffle(perm);
  if (o.world_size == 1) return perm;
  const std::size_t per_rank = n / static_cast<std::size_t>(o.world_size);
  std::vector<std::int64_t> mine(per_rank);
  for (std::size_t i = 0; i < per_rank; ++i) mine[i] = perm[i * o.world_size + o.rank];
  return mine;
}

std::size_t batchesFor(std::size_t n, const LoaderOptions& o) {
  const std::size_t per_rank = o.world_size == 1 ? n : n / static_cast<std::size_t>(o.world_size);
  const auto b = static_cast<std::size_t>(o.batch_size);
  return o.drop_last ? per_rank / b : (per_rank + b - 1) / b;
}

std::size_t roundUp(std::size_t v, std::size_t a) {
  return (v + a - 1) / a * a;
}

std::string mib(std::size_t bytes) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f MiB", bytes / 1048576.0);
  return buf;
}

// Memory a new shared mapping may take: MemAvailable, and the cgroup's headroom when limited.
std::size_t availableMemory() {
  std::size_t avail = SIZE_MAX;
  std::ifstream mi("/proc/meminfo");
  std::string key;
  std::size_t kb = 0;
  std::string unit;
  while (mi >> key >> kb) {
    std::getline(mi, unit);
    if (key == "MemAvailable:") avail = kb * 1024;
  }
  std::ifstream mx("/sys/fs/cgroup/memory.max"), cur("/sys/fs/cgroup/memory.current");
  std::string max_text;
  std::size_t used = 0;
  if (mx >> max_text && max_text != "max" && cur >> used) {
    const std::size_t limit = std::stoull(max_text);
    avail = std::min(avail, limit > used ? limit - used : 0);
  }
  return avail;
}

// The names of this process's threads (comm), to say who runs besides the main thread.
std::vector<std::string> threadNames() {
  std::vector<std::string> out;
  if (DIR* d = opendir("/proc/self/task")) {
    while (dirent* e = readdir(d)) {
      if (e->d_name[0] == '.') continue;
      std::ifstream comm(std::string("/proc/self/task/") + e->d_name + "/comm");
      std::string name;
      std::getline(comm, name);
      out.push_back(name);
    }
    closedir(d);
  }
  return out;
}

// An anonymous shared mapping backed by a memfd: inherited across fork, never named in /dev/shm.
struct Memfd {
  int fd = -1;
  std::uint8_t* map = nullptr;
  std::size_t bytes = 0;
  explicit Memfd(const char* name) {
    fd = memfd_create(name, MFD_CLOEXEC);
    if (fd < 0) throw Error("loader", std::string("memfd_create failed: ") + std::strerror(errno));
  }
  ~Memfd() {
    unmap();
    if (fd >= 0) ::close(fd);
  }
  void unmap() {
    if (map) munmap(map, bytes);
    map = nullptr;
  }
  // Sizes and reserves the pages (fallocate: a lack of memory is ENOSPC here, not SIGBUS later).
  void allocate(std::size_t n, const std::string& what) {
    const std::size_t avail = availableMemory();
    if (n > avail)
      throw Error("loader", what + " need " + mib(n) + " of shared memory but only " + mib(avail) +
                                " are available; lower batch_size, prefetch or workers");
    if (ftruncate(fd, static_cast<off_t>(n)) != 0 || fallocate(fd, 0, 0, static_cast<off_t>(n)) != 0)
      throw Error("loader", what + " need " + mib(n) + " of shared memory: " + std::strerror(errno));
    bytes = n;
    void* p = mmap(nullptr, n, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    if (p == MAP_FAILED) throw Error("loader", what + ": mmap of " + mib(n) + " failed: " + std::strerror(errno));
    map = static_cast<std::uint8_t*>(p);
  }
};

class BlobImpl : public SharedBlob {
 public:
  explicit BlobImpl(Memfd& m) : m_(m) {}
  std::uint8_t* allocate(std::size_t bytes) override {
    if (m_.map) throw Error("loader", "SharedBlob::allocate called twice");
    if (bytes == 0) return nullptr;
    m_.allocate(bytes, "the dataset's shared data");
    return m_.map;
  }

 private:
  Memfd& m_;
};

// ---------------------------------------------------------------- pipe messages

enum : std::uint32_t { kCmdReady = 1, kCmdRun = 2, kCmdExit = 3 };
enum : std::uint32_t { kResOk = 1, kResError = 2, kResAttached = 3 };

struct Cmd {
  std::uint32_t type = 0, slot = 0;
  std::uint64_t epoch = 0, batch = 0;  // kCmdReady: batch = the blob's size
  std::uint32_t count = 0, pad = 0;
};
struct Res {
  std::uint32_t type = 0, slot = 0;
  std::uint64_t epoch = 0, batch = 0;
  std::uint32_t skipped = 0, payload = 0;  // payload bytes follow: indices (ok) or the message (error)
};

// Whole reads/writes; false on end-of-file or a broken pipe.
bool writeAll(int fd, const void* p, std::size_t n) {
  const auto* c = static_cast<const char*>(p);
  while (n) {
    const ssize_t w = ::send(fd, c, n, MSG_NOSIGNAL);  // a dead peer is EPIPE, not SIGPIPE
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) return false;
    c += w;
    n -= static_cast<std::size_t>(w);
  }
  return true;
}
bool readAll(int fd, void* p, std::size_t n) {
  auto* c = static_cast<char*>(p);
  while (n) {
    const ssize_t r = ::read(fd, c, n);
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) return false;
    c += r;
    n -= static_cast<std::size_t>(r);
  }
  return true;
}

// The slots' memory and free list; shared with every outstanding Batch lease, so a batch the
// caller keeps after the Loader is gone still points at mapped memory.
struct SlotPool {
  Memfd mem{"cvml-loader-slots"};
  std::size_t control_bytes = 0, slot_bytes = 0;
  int slots = 0;
  std::mutex mutex;
  std::vector<int> free;
  std::uint8_t* slot(int s) const { return mem.map + control_bytes + static_cast<std::size_t>(s) * slot_bytes; }
  std::atomic<std::int64_t>* current(int worker) const {
    return reinterpret_cast<std::atomic<std::int64_t>*>(mem.map) + worker;
  }
  void release(int s) {
    std::lock_guard<std::mutex> lock(mutex);
    free.push_back(s);
  }
  int acquire() {
    std::lock_guard<std::mutex> lock(mutex);
    if (free.empty()) return -1;
    // Lowest index first: the slot sequence is the same in every run.
    auto it = std::min_element(free.begin(), free.end());
    const int s = *it;
    free.erase(it);
    return s;
  }
};

struct Worker {
  int pid = -1;
  int cmd_fd = -1;  // the parent's end of the worker's socket pair (commands out, results in)
  int res_fd = -1;  // the same descriptor
  int in_flight = 0;
  bool alive = true;
  std::chrono::steady_clock::time_point last_heard;
};

std::string describeExit(int status) {
  if (WIFSIGNALED(status)) {
    const int sig = WTERMSIG(status);
    return std::string("was killed by signal ") + std::to_string(sig) + " (" + strsignal(sig) + ")";
  }
  if (WIFEXITED(status)) return "exited with status " + std::to_string(WEXITSTATUS(status));
  return "stopped";
}

}  // namespace

// ---------------------------------------------------------------- the loader

struct Loader::Impl {
  std::shared_ptr<Dataset> dataset;
  LoaderOptions o;
  std::vector<FieldSpec> fields;
  std::vector<std::size_t> field_offset;  // within a slot
  std::shared_ptr<SlotPool> pool = std::make_shared<SlotPool>();
  Memfd blob{"cvml-loader-blob"};
  std::vector<Worker> workers;
  int parent_pid = 0;
  std::size_t n = 0, batches = 0;

  // Stream state.
  bool started = false;
  Position pos;
  // Batches are numbered globally, g = epoch * batches + batch, so that dispatch runs on into the
  // next epoch while the caller finishes this one (no pipeline drain at every epoch boundary).
  std::uint64_t next_dispatch = 0;                            // global number of the next batch to hand to a worker
  std::map<std::uint64_t, std::vector<std::int64_t>> orders;  // epoch -> its sample order (at most 2 kept)
  struct Ready {
    int slot = -1;
    std::vector<std::int64_t> used;
    std::uint32_t skipped = 0;  // counted in stats when the batch is returned, not when it arrives
  };
  std::map<std::uint64_t, Ready> ready;                    // global batch -> its slot
  std::map<std::uint64_t, std::pair<int, int>> in_flight;  // global batch -> (slot, worker)
  std::uint64_t global(std::uint64_t epoch, std::uint64_t batch) const { return epoch * batches + batch; }
  LoaderStats stats;

  std::vector<std::int64_t> indicesOf(std::uint64_t epoch, std::uint64_t b) {
    auto it = orders.find(epoch);
    if (it == orders.end()) {
      while (orders.size() >= 2) orders.erase(orders.begin());
      it = orders.emplace(epoch, epochOrder(n, o, epoch)).first;
    }
    const std::vector<std::int64_t>& order = it->second;
    const std::size_t bs = static_cast<std::size_t>(o.batch_size), first = b * bs;
    const std::size_t last = std::min(order.size(), first + bs);
    return {order.begin() + static_cast<std::ptrdiff_t>(first), order.begin() + static_cast<std::ptrdiff_t>(last)};
  }

  SampleOut outFor(int slot, std::size_t j) const {
    SampleOut out;
    for (std::size_t f = 0; f < fields.size(); ++f)
      out.field.push_back(pool->slot(slot) + field_offset[f] + j * fields[f].bytes());
    return out;
  }

  // Fills one batch into `slot` (in a worker, or in the parent with workers = 0). Returns the
  // indices actually loaded (substitutes under skip_bad) and counts the substitutes.
  std::vector<std::int64_t> fill(int worker, int slot, std::uint64_t epoch, const std::vector<std::int64_t>& idx,
                                 std::uint32_t& skipped) {
    std::vector<std::int64_t> used(idx.size());
    SampleContext ctx;
    ctx.epoch = epoch;
    ctx.seed = o.seed;
    for (std::size_t j = 0; j < idx.size(); ++j) {
      const SampleOut out = outFor(slot, j);
      std::int64_t i = idx[j];
      for (std::size_t attempt = 0;; ++attempt) {
        pool->current(worker)->store(i);
        ctx.index = static_cast<std::size_t>(i);
        try {
          dataset->sample(ctx, out);
          break;
        } catch (const std::exception& e) {
          if (!o.skip_bad || attempt + 1 >= std::min<std::size_t>(n, 16))
            throw Error("loader", "sample " + std::to_string(i) + " (batch " + std::to_string(pos.batch) +
                                      " of epoch " + std::to_string(epoch) + "): " + e.what());
          if (attempt == 0) ++skipped;
          log::warn("loader: skipping sample {}: {}", i, e.what());
          i = (idx[j] + static_cast<std::int64_t>(attempt) + 1) % static_cast<std::int64_t>(n);
        }
      }
      used[j] = i;
    }
    return used;
  }

  [[noreturn]] void workerMain(int w, int cmd_fd, int res_fd) {
    prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (getppid() != parent_pid) _exit(1);  // the parent died before prctl took effect
    signal(SIGINT, SIG_IGN);
    signal(SIGTERM, SIG_IGN);
    // This process is ours: keep freed memory (decoded images, file buffers) for the next sample
    // instead of mmap'ing, page-faulting and zeroing it anew every time (glibc's defaults).
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
    mallopt(M_TRIM_THRESHOLD, 1 << 30);
    mallopt(M_TOP_PAD, 16 << 20);
    // The worker processes are the loader's parallelism: one core each. OpenCV's own pool (TBB in
    // Debian's build) would split every resize across all cores, so that one worker used ~1.15 of
    // them (VIGOR: 52 samples/s, 46 pinned to one core) and W workers on W cores put two threads on
    // each, next to the trainer's. The parent's setting is its own (W = 0 runs in it untouched).
    cv::setNumThreads(1);
    const auto send = [&](Res r, const void* payload) {
      if (!writeAll(res_fd, &r, sizeof r) || (r.payload && !writeAll(res_fd, payload, r.payload))) _exit(1);
    };
    const auto sendError = [&](const Cmd& c, const std::string& msg) {
      Res r;
      r.type = kResError;
      r.slot = c.slot;
      r.epoch = c.epoch;
      r.batch = c.batch;
      r.payload = static_cast<std::uint32_t>(std::min<std::size_t>(msg.size(), 16384));
      send(r, msg.data());
    };
    Cmd c;
    if (!readAll(cmd_fd, &c, sizeof c) || c.type != kCmdReady) _exit(0);
    try {
      const std::uint8_t* shared = nullptr;
      if (c.batch) {
        void* p = mmap(nullptr, c.batch, PROT_READ, MAP_SHARED, blob.fd, 0);
        if (p == MAP_FAILED)
          throw Error("loader", std::string("mmap of the shared data failed: ") + std::strerror(errno));
        shared = static_cast<const std::uint8_t*>(p);
      }
      dataset->attach(shared, c.batch);
      Res r;
      r.type = kResAttached;
      send(r, nullptr);
    } catch (const std::exception& e) {
      sendError(c, e.what());
      _exit(1);
    }
    std::vector<std::int64_t> idx;
    for (;;) {
      if (!readAll(cmd_fd, &c, sizeof c) || c.type == kCmdExit) _exit(0);
      idx.resize(c.count);
      if (c.count && !readAll(cmd_fd, idx.data(), c.count * sizeof(std::int64_t))) _exit(0);
      try {
        pos.batch = c.batch;
        Res r;
        r.type = kResOk;
        r.slot = c.slot;
        r.epoch = c.epoch;
        r.batch = c.batch;
        const auto used = fill(w, static_cast<int>(c.slot), c.epoch, idx, r.skipped);
        r.payload = static_cast<std::uint32_t>(used.size() * sizeof(std::int64_t));
        send(r, used.data());
      } catch (const std::exception& e) {
        sendError(c, e.what());
      }
    }
  }

  void startWorkers() {
    parent_pid = getpid();
    // OpenBLAS starts its pool when it is loaded (fork-safe: it re-initialises through its own
    // pthread_atfork handlers), so a thread or two here is normal; more hint at a started LibTorch
    // or GDAL pool, whose state each worker would inherit half-copied.
    const auto threads = threadNames();
    if (threads.size() > 1) {
      std::string names;
      for (const auto& t : threads) names += (names.empty() ? "" : ", ") + t;
      log::debug("loader: forking {} workers while this process runs {} threads ({})", o.workers, threads.size(),
                 names);
    }
    std::vector<int> parent_fds;  // every fd a later child must close
    for (int w = 0; w < o.workers; ++w) {
      // One stream socket pair per worker: the parent's end is closed in every later child, so the
      // worker's death closes the last copy of its end and the parent reads end-of-file at once.
      int sv[2];
      if (socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, sv) != 0)
        throw Error("loader", std::string("socketpair failed: ") + std::strerror(errno));
      std::fflush(nullptr);
      const pid_t pid = fork();
      if (pid < 0) throw Error("loader", std::string("fork failed: ") + std::strerror(errno));
      if (pid == 0) {
        for (int fd : parent_fds) ::close(fd);
        ::close(sv[0]);
        workerMain(w, sv[1], sv[1]);
      }
      ::close(sv[1]);
      Worker wk;
      wk.pid = pid;
      wk.cmd_fd = sv[0];
      wk.res_fd = sv[0];
      workers.push_back(wk);
      parent_fds.push_back(sv[0]);
    }
  }

  void stopWorkers() {
    for (Worker& w : workers) {
      if (w.cmd_fd >= 0) {
        Cmd c;
        c.type = kCmdExit;
        writeAll(w.cmd_fd, &c, sizeof c);
        shutdown(w.cmd_fd, SHUT_WR);
      }
    }
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(2);
    for (Worker& w : workers) {
      if (w.pid <= 0) continue;
      int status = 0;
      while (waitpid(w.pid, &status, WNOHANG) == 0) {
        if (std::chrono::steady_clock::now() > deadline) {
          kill(w.pid, SIGKILL);
          waitpid(w.pid, &status, 0);
          break;
        }
        usleep(2000);
      }
      w.pid = -1;
    }
    for (Worker& w : workers) {
      if (w.cmd_fd >= 0) ::close(w.cmd_fd);
      w.cmd_fd = w.res_fd = -1;
    }
  }

  // A worker's pipe closed: it is dead. Reap it and say what it was doing.
  [[noreturn]] void workerDied(int wi) {
    Worker& w = workers[static_cast<std::size_t>(wi)];
    const int pid = w.pid;
    int status = 0;
    pid_t got = 0;
    for (int i = 0; i < 500 && (got = waitpid(pid, &status, WNOHANG)) == 0; ++i) usleep(2000);
    const std::string how = got == pid ? describeExit(status) : "closed its socket";
    const std::int64_t sample = pool->current(wi)->load();
    std::string what;
    for (const auto& [g, sw] : in_flight)
      if (sw.second == wi) {
        what = " while loading sample " + std::to_string(sample) + " (batch " + std::to_string(g % batches) +
               " of epoch " + std::to_string(g / batches) + ")";
        break;
      }
    if (got == pid) w.pid = -1;
    w.alive = false;
    throw Error("loader", "worker " + std::to_string(wi) + " (pid " + std::to_string(pid) + ") " + how + what);
  }

  // Waits for one message from any worker and handles it.
  void receive() {
    std::vector<pollfd> fds;
    for (const Worker& w : workers) fds.push_back({w.res_fd, POLLIN, 0});
    const int rc = poll(fds.data(), fds.size(), 1000);
    if (rc < 0 && errno != EINTR) throw Error("loader", std::string("poll failed: ") + std::strerror(errno));
    const auto now = std::chrono::steady_clock::now();
    if (rc <= 0) {
      for (std::size_t wi = 0; wi < workers.size(); ++wi) {
        const Worker& w = workers[wi];
        if (o.worker_timeout_s > 0 && w.in_flight > 0 &&
            std::chrono::duration<double>(now - w.last_heard).count() > o.worker_timeout_s)
          throw Error("loader", "worker " + std::to_string(wi) + " (pid " + std::to_string(w.pid) +
                                    ") sent nothing for " + std::to_string(static_cast<int>(o.worker_timeout_s)) +
                                    " s while loading sample " +
                                    std::to_string(pool->current(static_cast<int>(wi))->load()));
      }
      return;
    }
    for (std::size_t wi = 0; wi < workers.size(); ++wi) {
      if (!(fds[wi].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      Worker& w = workers[wi];
      Res r;
      if (!readAll(w.res_fd, &r, sizeof r)) workerDied(static_cast<int>(wi));
      std::string payload(r.payload, '\0');
      if (r.payload && !readAll(w.res_fd, payload.data(), r.payload)) workerDied(static_cast<int>(wi));
      w.last_heard = now;
      if (r.type == kResError)
        throw Error("loader",
                    "worker " + std::to_string(wi) + ": " + payload.substr(payload.rfind("loader: ", 0) == 0 ? 8 : 0));
      if (r.type != kResOk) throw Error("loader", "worker " + std::to_string(wi) + " sent an unexpected message");
      --w.in_flight;
      in_flight.erase(global(r.epoch, r.batch));
      Ready rd;
      rd.slot = static_cast<int>(r.slot);
      rd.skipped = r.skipped;
      rd.used.resize(r.payload / sizeof(std::int64_t));
      std::memcpy(rd.used.data(), payload.data(), r.payload);
      ready.emplace(global(r.epoch, r.batch), std::move(rd));
    }
  }

  void dispatch() {
    for (;;) {
      // The least busy worker takes the next batch (a worker that runs ahead is not held back by
      // a slower one; which worker computes a batch never changes its bytes).
      int wi = -1;
      for (std::size_t i = 0; i < workers.size(); ++i)
        if (workers[i].in_flight < o.prefetch &&
            (wi < 0 || workers[i].in_flight < workers[static_cast<std::size_t>(wi)].in_flight))
          wi = static_cast<int>(i);
      if (wi < 0) return;
      Worker& w = workers[static_cast<std::size_t>(wi)];
      const int slot = pool->acquire();
      if (slot < 0) return;
      const std::uint64_t epoch = next_dispatch / batches, b = next_dispatch % batches;
      const auto idx = indicesOf(epoch, b);
      Cmd c;
      c.type = kCmdRun;
      c.slot = static_cast<std::uint32_t>(slot);
      c.epoch = epoch;
      c.batch = b;
      c.count = static_cast<std::uint32_t>(idx.size());
      if (!writeAll(w.cmd_fd, &c, sizeof c) || !writeAll(w.cmd_fd, idx.data(), idx.size() * sizeof(std::int64_t)))
        workerDied(wi);
      if (w.in_flight == 0) w.last_heard = std::chrono::steady_clock::now();
      ++w.in_flight;
      in_flight.emplace(next_dispatch, std::make_pair(slot, wi));
      ++next_dispatch;
    }
  }

  void drain() {
    while (!in_flight.empty()) receive();
    for (auto& [b, rd] : ready) pool->release(rd.slot);
    ready.clear();
  }

  Batch makeBatch(std::uint64_t b, Ready rd) {
    Batch out;
    out.epoch = pos.epoch;
    out.index = b;
    out.size = static_cast<int>(rd.used.size());
    out.fields = &fields;
    for (std::size_t f = 0; f < fields.size(); ++f) out.data.push_back(pool->slot(rd.slot) + field_offset[f]);
    out.samples = std::move(rd.used);
    std::shared_ptr<SlotPool> keep = pool;
    const int slot = rd.slot;
    out.lease = std::shared_ptr<void>(pool->slot(slot), [keep, slot](void*) { keep->release(slot); });
    return out;
  }
};

Loader::Loader(std::shared_ptr<Dataset> dataset, const LoaderOptions& options) : impl_(std::make_unique<Impl>()) {
  options.check();
  Impl& m = *impl_;
  m.dataset = std::move(dataset);
  m.o = options;
  m.n = m.dataset->size();
  if (m.n == 0) throw Error("loader", "the dataset is empty");
  m.fields = m.dataset->fields();
  m.batches = batchesFor(m.n, m.o);
  if (m.batches == 0)
    throw Error("loader", "the dataset's " + std::to_string(m.n) + " samples make no batch of " +
                              std::to_string(m.o.batch_size) + (m.o.world_size > 1 ? " per rank" : "") +
                              " with drop_last");
  // Slot layout: fields one after another, each 64-byte aligned; slots page-aligned (pinnable).
  std::size_t off = 0;
  for (const FieldSpec& f : m.fields) {
    m.field_offset.push_back(off);
    off = roundUp(off + f.bytes() * static_cast<std::size_t>(m.o.batch_size), 64);
  }
  SlotPool& p = *m.pool;
  p.slot_bytes = roundUp(std::max<std::size_t>(off, 64), 4096);
  p.control_bytes = roundUp(sizeof(std::int64_t) * static_cast<std::size_t>(std::max(1, m.o.workers)), 4096);
  p.slots = std::max(1, m.o.workers) * m.o.prefetch + m.o.extra_slots;
  p.mem.allocate(p.control_bytes + p.slot_bytes * static_cast<std::size_t>(p.slots),
                 "the loader's " + std::to_string(p.slots) + " batch slots (" + mib(p.slot_bytes) + " each)");
  for (int s = 0; s < p.slots; ++s) p.free.push_back(s);
  for (int w = 0; w < std::max(1, m.o.workers); ++w) p.current(w)->store(-1);

  try {
    if (m.o.workers > 0) m.startWorkers();
    // Processes forked later (another loader's workers, a popen) need not inherit these slots.
    madvise(p.mem.map, p.mem.bytes, MADV_DONTFORK);
    BlobImpl blob(m.blob);
    m.dataset->prepare(blob);
    const std::size_t blob_bytes = m.blob.bytes;
    if (m.o.workers == 0) {
      m.dataset->attach(m.blob.map, blob_bytes);
    } else {
      // The workers map the blob read-only; this process's writable mapping is not needed again.
      m.blob.unmap();
      for (Worker& w : m.workers) {
        Cmd c;
        c.type = kCmdReady;
        c.batch = blob_bytes;
        if (!writeAll(w.cmd_fd, &c, sizeof c)) m.workerDied(static_cast<int>(&w - m.workers.data()));
      }
      for (std::size_t wi = 0; wi < m.workers.size(); ++wi) {
        Res r;
        if (!readAll(m.workers[wi].res_fd, &r, sizeof r)) m.workerDied(static_cast<int>(wi));
        std::string payload(r.payload, '\0');
        if (r.payload && !readAll(m.workers[wi].res_fd, payload.data(), r.payload)) m.workerDied(static_cast<int>(wi));
        if (r.type != kResAttached) throw Error("loader", "worker " + std::to_string(wi) + ": " + payload);
      }
    }
    m.stats.shared_bytes = p.mem.bytes + blob_bytes;
  } catch (...) {
    m.stopWorkers();
    throw;
  }
}

Loader::~Loader() {
  impl_->stopWorkers();
}

std::size_t Loader::batchesPerEpoch() const {
  return impl_->batches;
}
const std::vector<FieldSpec>& Loader::fields() const {
  return impl_->fields;
}
const LoaderOptions& Loader::options() const {
  return impl_->o;
}
Position Loader::position() const {
  return impl_->pos;
}
LoaderStats Loader::stats() const {
  return impl_->stats;
}
const std::uint8_t* Loader::regionBegin() const {
  return impl_->pool->mem.map;
}
const std::uint8_t* Loader::regionEnd() const {
  return impl_->pool->mem.map + impl_->pool->mem.bytes;
}
std::vector<int> Loader::workerPids() const {
  std::vector<int> out;
  for (const Worker& w : impl_->workers) out.push_back(w.pid);
  return out;
}

void Loader::start(Position from) {
  Impl& m = *impl_;
  const std::uint64_t g = m.global(from.epoch, std::min<std::uint64_t>(from.batch, m.batches));
  // Continuing where the stream stands (typically {epoch + 1, 0} after an epoch's end) keeps the
  // batches already dispatched; anything else discards them.
  const bool continuation = m.started && g == m.global(m.pos.epoch, m.pos.batch);
  if (!m.workers.empty() && !continuation) {
    m.drain();
    m.next_dispatch = g;
  }
  if (!m.started) m.next_dispatch = g;
  m.pos = {from.epoch, std::min<std::uint64_t>(from.batch, m.batches)};
  m.started = true;
}

std::optional<Batch> Loader::next() {
  Impl& m = *impl_;
  if (!m.started) start({0, 0});
  if (m.pos.batch >= m.batches) return std::nullopt;
  const std::uint64_t b = m.pos.batch;
  const auto t0 = std::chrono::steady_clock::now();
  Impl::Ready rd;
  if (m.workers.empty()) {
    const int slot = m.pool->acquire();
    if (slot < 0)
      throw Error("loader", "all " + std::to_string(m.pool->slots) +
                                " batch slots are held by the caller; release earlier batches or raise extra_slots");
    std::uint32_t skipped = 0;
    try {
      rd.used = m.fill(0, slot, m.pos.epoch, m.indicesOf(m.pos.epoch, b), skipped);
    } catch (...) {
      m.pool->release(slot);
      throw;
    }
    rd.slot = slot;
    rd.skipped = skipped;
  } else {
    const std::uint64_t g = m.global(m.pos.epoch, b);
    m.dispatch();
    while (!m.ready.count(g)) {
      if (!m.in_flight.count(g) && m.next_dispatch <= g && m.in_flight.empty())
        throw Error("loader", "all " + std::to_string(m.pool->slots) +
                                  " batch slots are held by the caller; release earlier batches or raise extra_slots");
      m.receive();
      m.dispatch();
    }
    rd = std::move(m.ready.at(g));
    m.ready.erase(g);
  }
  m.stats.wait_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  m.stats.skipped += rd.skipped;
  ++m.stats.batches;
  ++m.pos.batch;
  Batch out = m.makeBatch(b, std::move(rd));
  if (!m.workers.empty()) m.dispatch();
  return out;
}

std::vector<std::int64_t> batchIndices(std::size_t dataset_size, const LoaderOptions& options, std::uint64_t epoch,
                                       std::uint64_t batch) {
  const auto order = epochOrder(dataset_size, options, epoch);
  const std::size_t bs = static_cast<std::size_t>(options.batch_size), first = batch * bs;
  if (first >= order.size()) return {};
  const std::size_t last = std::min(order.size(), first + bs);
  return {order.begin() + static_cast<std::ptrdiff_t>(first), order.begin() + static_cast<std::ptrdiff_t>(last)};
}

}  // namespace cvml::loader
