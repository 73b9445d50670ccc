#pragma once
// Logging: "level: message" lines on stderr, through spdlog.
//
// Use cvml::log::info("read {} tiles", n) and friends (fmt syntax). Tools set the level from
// --verbose / --quiet through setLogLevel(). libgeo routes GDAL's CPLError messages here too
// (see cvml/geo/gdal_support.hpp), so one switch controls everything printed.

#include <spdlog/spdlog.h>

#include <utility>

namespace cvml {

enum class LogLevel { kDebug, kInfo, kWarning, kError, kOff };

// Sets the process-wide threshold (default kInfo). Thread-safe.
void setLogLevel(LogLevel level);
LogLevel logLevel();

namespace log {
// The project's logger (created on first use; writes to stderr).
spdlog::logger& logger();

template <typename... Args>
void debug(spdlog::format_string_t<Args...> fmt, Args&&... args) {
  logger().debug(fmt, std::forward<Args>(args)...);
}
template <typename... Args>
void info(spdlog::format_string_t<Args...> fmt, Args&&... args) {
  logger().info(fmt, std::forward<Args>(args)...);
}
template <typename... Args>
void warn(spdlog::format_string_t<Args...> fmt, Args&&... args) {
  logger().warn(fmt, std::forward<Args>(args)...);
}
template <typename... Args>
void error(spdlog::format_string_t<Args...> fmt, Args&&... args) {
  logger().error(fmt, std::forward<Args>(args)...);
}
}  // namespace log

}  // namespace cvml
