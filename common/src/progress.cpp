#include "cvml/common/progress.hpp"

#include <unistd.h>

#include <cmath>
#include <cstdio>

namespace cvml {

namespace {
std::atomic<ProgressMode> g_mode{ProgressMode::kAuto};

std::string formatDuration(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "?";
  const auto s = static_cast<long long>(seconds + 0.5);
  char buf[32];
  if (s >= 3600)
    std::snprintf(buf, sizeof buf, "%lld:%02lld:%02lld", s / 3600, (s / 60) % 60, s % 60);
  else
    std::snprintf(buf, sizeof buf, "%lld:%02lld", s / 60, s % 60);
  return buf;
}
}  // namespace

void setDefaultProgressMode(ProgressMode mode) {
  g_mode = mode;
}
ProgressMode defaultProgressMode() {
  return g_mode;
}

Progress::Progress(std::string label, std::uint64_t total, ProgressMode mode, double plain_interval_s)
    : label_(std::move(label)),
      total_(total),
      mode_(mode == ProgressMode::kAuto ? g_mode.load() : mode),
      interval_s_(plain_interval_s),
      start_(std::chrono::steady_clock::now()) {
  if (mode_ == ProgressMode::kAuto) mode_ = ::isatty(STDERR_FILENO) ? ProgressMode::kBar : ProgressMode::kLines;
  const double first = mode_ == ProgressMode::kBar ? 0.1 : interval_s_;
  next_draw_ns_ = static_cast<std::int64_t>(first * 1e9);
}

Progress::~Progress() {
  finish();
}

void Progress::add(std::uint64_t n) {
  done_.fetch_add(n, std::memory_order_relaxed);
  if (mode_ != ProgressMode::kOff) maybeDraw(false);
}

void Progress::setDetail(std::string detail) {
  std::lock_guard<std::mutex> lock(draw_mutex_);
  detail_ = std::move(detail);
}

void Progress::finish() {
  if (mode_ == ProgressMode::kOff) return;
  maybeDraw(true);
}

std::string Progress::formatLine(const std::string& label, std::uint64_t done, std::uint64_t total, double elapsed_s,
                                 bool bar) {
  const double rate = elapsed_s > 0 ? static_cast<double>(done) / elapsed_s : 0.0;
  char rate_buf[32];
  std::snprintf(rate_buf, sizeof rate_buf, rate >= 100 ? "%.0f/s" : "%.1f/s", rate);
  std::string out;
  const bool known = total > 0;
  const double fraction = known ? std::min(1.0, static_cast<double>(done) / total) : 0.0;
  const std::string eta =
      known && rate > 0 ? formatDuration(static_cast<double>(total - std::min(done, total)) / rate) : "?";
  const std::string counts = known ? std::to_string(done) + "/" + std::to_string(total) : std::to_string(done);
  if (bar) {
    out = label;
    if (known) {
      constexpr int kWidth = 24;
      const int filled = static_cast<int>(fraction * kWidth);
      out += " [" + std::string(filled, '#') + std::string(kWidth - filled, '.') + "]";
      char pct[16];
      std::snprintf(pct, sizeof pct, " %3d%%", static_cast<int>(fraction * 100));
      out += pct;
    }
    out += "  " + counts + "  " + rate_buf;
    if (known) out += "  ETA " + eta;
  } else {
    out = label + ": " + counts;
    if (known) out += " (" + std::to_string(static_cast<int>(fraction * 100)) + "%)";
    out += ", " + std::string(rate_buf);
    if (known) out += ", ETA " + eta;
  }
  return out;
}

void Progress::maybeDraw(bool final_draw) {
  const auto now = std::chrono::steady_clock::now();
  const std::int64_t elapsed_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(now - start_).count();
  if (!final_draw && elapsed_ns < next_draw_ns_.load(std::memory_order_relaxed)) return;
  std::unique_lock<std::mutex> lock(draw_mutex_, std::defer_lock);
  if (final_draw)
    lock.lock();
  else if (!lock.try_lock())
    return;
  if (finished_) return;
  const double elapsed_s = elapsed_ns * 1e-9;
  const bool bar = mode_ == ProgressMode::kBar;
  const std::string line =
      formatLine(label_, done(), total_, elapsed_s, bar) + (detail_.empty() ? "" : " | " + detail_);
  if (bar) {
    std::fprintf(stderr, "\r%s\033[K%s", line.c_str(), final_draw ? "\n" : "");
    drew_bar_ = true;
  } else if (final_draw || elapsed_s >= interval_s_) {
    std::fprintf(stderr, "%s\n", line.c_str());
  }
  std::fflush(stderr);
  const double step = bar ? 0.1 : interval_s_;
  next_draw_ns_ = elapsed_ns + static_cast<std::int64_t>(step * 1e9);
  if (final_draw) finished_ = true;
}

}  // namespace cvml
