#include "cvml/common/log.hpp"

#include <spdlog/sinks/stdout_sinks.h>

#include <atomic>

namespace cvml {

namespace {
std::atomic<LogLevel> g_level{LogLevel::kInfo};

spdlog::level::level_enum toSpd(LogLevel level) {
  switch (level) {
    case LogLevel::kDebug:
      return spdlog::level::debug;
    case LogLevel::kInfo:
      return spdlog::level::info;
    case LogLevel::kWarning:
      return spdlog::level::warn;
    case LogLevel::kError:
      return spdlog::level::err;
    case LogLevel::kOff:
      return spdlog::level::off;
  }
  return spdlog::level::info;
}
}  // namespace

namespace log {
spdlog::logger& logger() {
  // A plain (uncoloured, unregistered) stderr logger: stdout stays free for tools' data output.
  static spdlog::logger instance = [] {
    spdlog::logger l("cvml", std::make_shared<spdlog::sinks::stderr_sink_mt>());
    l.set_pattern("%l: %v");
    l.set_level(toSpd(g_level));
    return l;
  }();
  return instance;
}
}  // namespace log

void setLogLevel(LogLevel level) {
  g_level = level;
  log::logger().set_level(toSpd(level));
}

LogLevel logLevel() {
  return g_level;
}

}  // namespace cvml
