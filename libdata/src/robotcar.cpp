#include "cvml/data/robotcar.hpp"

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml::data {

namespace {
std::string firstComponent(std::string_view path) { return std::string(path.substr(0, path.find('/'))); }

void checkPath(std::string_view p, const std::filesystem::path& file, std::size_t line) {
  if (!isSafeRelativePath(p))
    throw Error("robotcar", where(file, line) + ": path '" + std::string(p) +
                                "' must be relative and must not contain '..'");
}
}  // namespace

std::vector<RobotCarEntry> readRobotCarList(const std::filesystem::path& path) {
  const auto lines = readLines(path, "robotcar");
  std::vector<RobotCarEntry> out;
  out.reserve(lines.size());
  for (std::size_t i = 0; i < lines.size(); ++i) {
    const std::size_t ln = i + 1;
    if (trim(lines[i]).empty()) continue;
    const auto f = splitWhitespace(lines[i]);
    if (f.size() != 4)
      throw Error("robotcar", where(path, ln) + ": expected 4 fields (ground satellite easting "
                                                "northing), got " + std::to_string(f.size()));
    checkPath(f[0], path, ln);
    checkPath(f[1], path, ln);
    RobotCarEntry e;
    e.ground = std::string(f[0]);
    e.satellite = std::string(f[1]);
    e.traversal = firstComponent(f[0]);
    if (firstComponent(f[1]) != e.traversal)
      throw Error("robotcar", where(path, ln) + ": ground and satellite paths name different "
                                                "traversals");
    e.easting_m = parseDouble(f[2], "robotcar", where(path, ln) + ": easting");
    e.northing_m = parseDouble(f[3], "robotcar", where(path, ln) + ": northing");
    e.line = ln;
    out.push_back(std::move(e));
  }
  return out;
}

std::vector<RobotCarLookup> readRobotCarLookup(const std::filesystem::path& path) {
  const auto lines = readLines(path, "robotcar");
  std::vector<RobotCarLookup> out;
  out.reserve(lines.size());
  for (std::size_t i = 0; i < lines.size(); ++i) {
    const std::size_t ln = i + 1;
    if (trim(lines[i]).empty()) continue;
    const auto f = splitWhitespace(lines[i]);
    if (f.size() != 2)
      throw Error("robotcar", where(path, ln) + ": expected 2 fields (raw image, ground image), got " +
                                  std::to_string(f.size()));
    checkPath(f[0], path, ln);
    checkPath(f[1], path, ln);
    RobotCarLookup l;
    l.raw_image = std::string(f[0]);
    l.ground = std::string(f[1]);
    const std::string_view name = f[0].substr(f[0].rfind('/') + 1);
    const std::string_view stem = name.substr(0, name.rfind('.'));
    l.timestamp_us = parseInt(stem, "robotcar", where(path, ln) + ": timestamp");
    out.push_back(std::move(l));
  }
  return out;
}

}  // namespace cvml::data
