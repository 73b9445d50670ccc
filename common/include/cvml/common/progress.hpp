#pragma once
// Progress reporting for long work, on stderr.
//
// On a terminal: one live line redrawn at most 10 times a second,
//   "stitch [#########...........]  45%  1234/5000  12.3/s  ETA 0:05"
// otherwise (CI logs, pipes): a plain line every `plain_interval_s` seconds and one at the end,
//   "stitch: 1234/5000 (45%), 12.3/s, ETA 0:05"
// add() is thread-safe and cheap (an atomic add; drawing is rate-limited and never blocks a
// worker: a thread that finds another one drawing simply skips).

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace cvml {

enum class ProgressMode {
  kAuto,   // bar when stderr is a terminal, plain lines otherwise
  kBar,    // always the live bar
  kLines,  // always plain lines
  kOff     // nothing (--quiet)
};

// Process-wide default used by Progress objects built with kAuto (tools set it from
// --progress / --quiet).
void setDefaultProgressMode(ProgressMode mode);
ProgressMode defaultProgressMode();

class Progress {
 public:
  // total = 0 means unknown: no percentage or ETA is shown.
  Progress(std::string label, std::uint64_t total, ProgressMode mode = ProgressMode::kAuto,
           double plain_interval_s = 5.0);
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;
  ~Progress();

  void add(std::uint64_t n = 1);
  // Text appended to every report after " | " (e.g. "loss 3.21, stall 1.0 %"). Thread-safe.
  void setDetail(std::string detail);
  std::uint64_t done() const { return done_.load(std::memory_order_relaxed); }
  // Draws the final state once (also done by the destructor).
  void finish();

  // The text of one report, for tests: elapsed seconds and count given.
  static std::string formatLine(const std::string& label, std::uint64_t done, std::uint64_t total, double elapsed_s,
                                bool bar);

 private:
  void maybeDraw(bool final_draw);

  std::string label_;
  std::uint64_t total_;
  ProgressMode mode_;
  double interval_s_;
  std::atomic<std::uint64_t> done_{0};
  std::chrono::steady_clock::time_point start_;
  std::atomic<std::int64_t> next_draw_ns_{0};
  std::mutex draw_mutex_;
  bool finished_ = false;
  std::string detail_;  // guarded by draw_mutex_
  bool drew_bar_ = false;
};

}  // namespace cvml
