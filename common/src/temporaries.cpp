#include "cvml/common/temporaries.hpp"

#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cerrno>
#include <climits>
#include <cstring>
#include <fstream>
#include <mutex>
#include <system_error>

#include "cvml/common/log.hpp"
#include "cvml/common/text.hpp"

namespace fs = std::filesystem;

namespace cvml::temporaries {

namespace {

// The start time of a process (field 22 of /proc/<pid>/stat), or "" when it does not exist.
std::string startTime(long pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string stat;
  if (!in || !std::getline(in, stat)) return "";
  const auto close = stat.rfind(')');  // the command name may hold spaces and parentheses
  if (close == std::string::npos) return "";
  const auto fields = splitWhitespace(std::string_view(stat).substr(close + 1));
  // After ")": field 3 (state) is fields[0], so field 22 is fields[19].
  return fields.size() > 19 ? std::string(fields[19]) : "";
}

struct Slot {
  std::atomic<bool> used{false};
  bool folder = false;
  char path[PATH_MAX] = {};
};
std::array<Slot, 256> g_slots;
std::mutex g_mutex;

// Async-signal-safe removal of a folder tree (openat / getdents64 / unlinkat only; no allocation).
void removeTreeAt(int parent_fd, const char* name, int depth) {
  if (depth > 32) return;
  const int fd = ::openat(parent_fd, name, O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
  if (fd < 0) {
    ::unlinkat(parent_fd, name, 0);
    return;
  }
  alignas(8) char buf[4096];
  for (int pass = 0; pass < 64; ++pass) {
    bool removed = false;
    ::lseek(fd, 0, SEEK_SET);
    for (;;) {
      const long n = ::syscall(SYS_getdents64, fd, buf, sizeof buf);
      if (n <= 0) break;
      for (long off = 0; off < n;) {
        struct Entry {
          unsigned long long ino;
          long long off;
          unsigned short reclen;
          unsigned char type;
          char name[1];
        };
        const Entry* e = reinterpret_cast<const Entry*>(buf + off);
        off += e->reclen;
        if (e->name[0] == '.' && (e->name[1] == 0 || (e->name[1] == '.' && e->name[2] == 0))) continue;
        if (e->type == DT_DIR)
          removeTreeAt(fd, e->name, depth + 1);
        else if (::unlinkat(fd, e->name, 0) != 0 && errno == EISDIR)
          removeTreeAt(fd, e->name, depth + 1);
        removed = true;
      }
    }
    if (!removed) break;
  }
  ::close(fd);
  ::unlinkat(parent_fd, name, AT_REMOVEDIR);
}

extern "C" void onTerminate(int sig) {
  for (Slot& s : g_slots) {
    if (!s.used.load(std::memory_order_acquire)) continue;
    if (s.folder)
      removeTreeAt(AT_FDCWD, s.path, 0);
    else
      ::unlink(s.path);
  }
  ::signal(sig, SIG_DFL);
  ::raise(sig);
}

void removeAny(const fs::path& p) {
  std::error_code ec;
  fs::remove_all(p, ec);
}

}  // namespace

std::string processTag() {
  const pid_t pid = ::getpid();
  const std::string start = startTime(pid);
  return std::to_string(pid) + "-" + (start.empty() ? std::string("0") : start);
}

int registerPath(const fs::path& path, bool folder) {
  const std::string abs = fs::absolute(path).string();
  if (abs.size() >= PATH_MAX) return -1;
  std::lock_guard<std::mutex> lock(g_mutex);
  for (std::size_t i = 0; i < g_slots.size(); ++i) {
    Slot& s = g_slots[i];
    if (s.used.load(std::memory_order_relaxed)) continue;
    std::memcpy(s.path, abs.c_str(), abs.size() + 1);
    s.folder = folder;
    s.used.store(true, std::memory_order_release);
    return static_cast<int>(i);
  }
  return -1;
}

void unregister(int id) noexcept {
  if (id < 0 || id >= static_cast<int>(g_slots.size())) return;
  g_slots[static_cast<std::size_t>(id)].used.store(false, std::memory_order_release);
}

void installSignalCleanup() {
  static std::once_flag once;
  std::call_once(once, [] {
    struct sigaction sa {};
    sa.sa_handler = onTerminate;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = SA_RESETHAND;
    sigaction(SIGINT, &sa, nullptr);
    sigaction(SIGTERM, &sa, nullptr);
  });
}

bool ownerAlive(std::string_view tag) {
  const auto parts = split(tag, '-');
  std::int64_t pid = 0;
  if (parts.empty() || !tryParseInt(parts[0], pid) || pid <= 0) return false;
  const std::string now = startTime(static_cast<long>(pid));
  if (now.empty()) return false;      // no such process
  if (parts.size() < 2) return true;  // older names: the pid alone (it may be reused)
  return now == parts[1];
}

std::vector<fs::path> removeStale(const fs::path& target) {
  std::vector<fs::path> removed;
  const fs::path given = target.parent_path();
  const fs::path parent = given.empty() ? fs::path(".") : given;
  const std::string prefix = "." + target.filename().string() + ".cvml-";
  std::error_code ec;
  fs::directory_iterator it(parent, ec);
  if (ec) return removed;
  std::vector<fs::path> candidates;
  for (const auto& e : it) {
    const std::string name = e.path().filename().string();
    if (name.rfind(prefix, 0) == 0) candidates.push_back(given / e.path().filename());
  }
  for (const fs::path& p : candidates) {
    // ".<name>.cvml-<tag>-<pid>-<start>-<n>[ext]" (or the older "-<pid>-<n>[ext]").
    const std::string rest = p.filename().string().substr(prefix.size());
    const auto f = split(rest, '-');
    if (f.size() < 3 || (f[0] != "tmp" && f[0] != "old")) continue;
    std::int64_t a = 0, b = 0;
    if (!tryParseInt(f[1], a)) continue;
    // With a start time there are 4 fields (tag, pid, start, n...); the older names have 3.
    const bool with_start = f.size() >= 4 && tryParseInt(f[2], b);
    const std::string owner = with_start ? std::string(f[1]) + "-" + std::string(f[2]) : std::string(f[1]);
    if (owner == processTag() || ownerAlive(owner)) continue;
    removeAny(p);
    log::warn("removed {}, a temporary left by a process that no longer runs (pid {}; killed?)", p.string(),
              std::string(f[1]));
    removed.push_back(p);
  }
  return removed;
}

}  // namespace cvml::temporaries
