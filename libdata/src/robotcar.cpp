#include "cvml/data/robotcar.hpp"

#include <algorithm>
#include <cmath>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml::data {

namespace {
std::string firstComponent(std::string_view path) {
  return std::string(path.substr(0, path.find('/')));
}

void checkPath(std::string_view p, const std::filesystem::path& file, std::size_t line) {
  if (!isSafeRelativePath(p))
    throw Error("robotcar",
                where(file, line) + ": path '" + std::string(p) + "' must be relative and must not contain '..'");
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
      throw Error("robotcar", where(path, ln) +
                                  ": expected 4 fields (ground satellite easting "
                                  "northing), got " +
                                  std::to_string(f.size()));
    checkPath(f[0], path, ln);
    checkPath(f[1], path, ln);
    RobotCarEntry e;
    e.ground = std::string(f[0]);
    e.satellite = std::string(f[1]);
    e.traversal = firstComponent(f[0]);
    if (firstComponent(f[1]) != e.traversal)
      throw Error("robotcar", where(path, ln) +
                                  ": ground and satellite paths name different "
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
      throw Error("robotcar",
                  where(path, ln) + ": expected 2 fields (raw image, ground image), got " + std::to_string(f.size()));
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

std::string robotCarImageStem(double easting_m, double northing_m) {
  return formatDouble(easting_m) + "_" + formatDouble(northing_m);
}

RobotCarEntry robotCarEntry(const std::string& date, double easting_m, double northing_m) {
  if (date.empty() || !isSafeRelativePath(date) || date.find('/') != std::string::npos)
    throw Error("robotcar", "traversal name '" + date + "' must be a plain name");
  const std::string name = robotCarImageStem(easting_m, northing_m) + ".png";
  RobotCarEntry e;
  e.ground = date + "/ground/" + name;
  e.satellite = date + "/satellite/" + name;
  e.traversal = date;
  e.easting_m = easting_m;
  e.northing_m = northing_m;
  return e;
}

RobotCarLookup robotCarLookup(const RobotCarEntry& entry, std::int64_t timestamp_us) {
  RobotCarLookup l;
  l.raw_image = entry.traversal + "/stereo/centre/" + std::to_string(timestamp_us) + ".png";
  l.ground = entry.ground;
  l.timestamp_us = timestamp_us;
  return l;
}

std::string formatRobotCarListLine(const RobotCarEntry& e) {
  return e.ground + " " + e.satellite + " " + formatDouble(e.easting_m) + " " + formatDouble(e.northing_m) + "\n";
}

std::string formatRobotCarLookupLine(const RobotCarLookup& l) {
  return l.raw_image + " " + l.ground + "\n";
}

std::vector<TraversalPose> readTraversalCsv(const std::filesystem::path& path) {
  const CsvTable t = CsvTable::read(path, "robotcar");
  t.require({"timestamp_us", "easting", "northing", "yaw_rad"});
  const bool has_kept = t.has("kept");
  std::vector<TraversalPose> out;
  out.reserve(t.rows());
  for (std::size_t r = 0; r < t.rows(); ++r) {
    TraversalPose p;
    p.timestamp_us = t.integer(r, "timestamp_us");
    p.easting_m = t.number(r, "easting");
    p.northing_m = t.number(r, "northing");
    p.yaw_rad = t.number(r, "yaw_rad");
    if (std::abs(p.yaw_rad) > 3.14159265358979323846 + 1e-9)
      throw Error("robotcar", t.where(r) + ": yaw_rad " + formatDouble(p.yaw_rad) + " is outside [-pi, pi]");
    if (has_kept) {
      const std::int64_t k = t.integer(r, "kept");
      if (k != 0 && k != 1) throw Error("robotcar", t.where(r) + ": kept must be 0 or 1, got " + std::to_string(k));
      p.kept = k == 1;
    }
    p.line = t.line(r);
    out.push_back(p);
  }
  std::stable_sort(out.begin(), out.end(),
                   [](const TraversalPose& a, const TraversalPose& b) { return a.timestamp_us < b.timestamp_us; });
  for (std::size_t i = 1; i < out.size(); ++i)
    if (out[i].timestamp_us == out[i - 1].timestamp_us)
      throw Error("robotcar", where(path, out[i].line) + ": timestamp " + std::to_string(out[i].timestamp_us) +
                                  " repeats line " + std::to_string(out[i - 1].line));
  return out;
}

std::string formatTraversalCsv(const std::vector<TraversalPose>& poses) {
  std::string csv = "timestamp_us,easting,northing,yaw_rad,kept\n";
  for (const TraversalPose& p : poses)
    csv += std::to_string(p.timestamp_us) + "," + formatDouble(p.easting_m) + "," + formatDouble(p.northing_m) + "," +
           formatDouble(p.yaw_rad) + "," + (p.kept ? "1" : "0") + "\n";
  return csv;
}

}  // namespace cvml::data
