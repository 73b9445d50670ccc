#include "cvml/data/poses.hpp"

#include <GeographicLib/Geodesic.hpp>

#include <cmath>
#include <map>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "cvml/data/robotcar.hpp"

namespace cvml::data {

namespace {
constexpr double kPi = 3.14159265358979323846;
double wrap360(double d) {
  d = std::fmod(d, 360.0);
  return d < 0 ? d + 360.0 : d;
}
}  // namespace

YawConvention parseYawConvention(const std::string& name) {
  if (name == "robotcar") return YawConvention::kRobotCar;
  if (name == "compass") return YawConvention::kCompass;
  if (name == "enu") return YawConvention::kEnu;
  throw Error("poses", "yaw convention '" + name + "' is not robotcar, compass or enu");
}

double compassDegrees(double value, YawConvention convention, bool radians) {
  const double deg = radians ? value * 180.0 / kPi : value;
  switch (convention) {
    case YawConvention::kRobotCar: return wrap360(deg - 90.0);  // west (270) at 0, clockwise
    case YawConvention::kCompass: return wrap360(deg);
    case YawConvention::kEnu: return wrap360(90.0 - deg);
  }
  return deg;
}

std::vector<Pose> readRobotCarPoses(const std::filesystem::path& list, const std::filesystem::path& yaw_npy) {
  if (!std::filesystem::is_regular_file(list)) throw Error("poses", list.string() + ": list file not found");
  if (!std::filesystem::is_regular_file(yaw_npy)) throw Error("poses", yaw_npy.string() + ": yaw file not found");
  const auto entries = readRobotCarList(list);
  const auto yaw = readNpy1D(yaw_npy);
  if (yaw.size() != entries.size())
    throw Error("poses", yaw_npy.string() + ": " + std::to_string(yaw.size()) + " yaw values for the " +
                             std::to_string(entries.size()) + " lines of " + list.string());
  std::vector<Pose> out;
  out.reserve(entries.size());
  for (std::size_t i = 0; i < entries.size(); ++i) {
    if (!std::isfinite(yaw[i]) || std::abs(yaw[i]) > kPi + 1e-6)
      throw Error("poses", yaw_npy.string() + ": value " + std::to_string(i) + " (for " + where(list, entries[i].line) +
                               ") is " + formatDouble(yaw[i]) + ", not a yaw in [-pi, pi]");
    Pose p;
    p.ground = entries[i].ground;
    p.x = entries[i].easting_m;
    p.y = entries[i].northing_m;
    p.heading_deg = compassDegrees(yaw[i], YawConvention::kRobotCar, true);
    p.source = list.string();
    p.line = entries[i].line;
    out.push_back(std::move(p));
  }
  return out;
}

std::vector<Pose> readCsvPoses(const std::filesystem::path& csv, YawConvention convention, bool radians) {
  const auto lines = readLines(csv, "poses");
  if (lines.empty()) throw Error("poses", csv.string() + ": empty file");
  std::map<std::string, std::size_t> col;
  const auto header = split(lines[0], ',');
  for (std::size_t i = 0; i < header.size(); ++i) col[std::string(trim(header[i]))] = i;
  for (const char* need : {"x", "y", "heading"})
    if (!col.count(need))
      throw Error("poses", where(csv, 1) + ": header needs columns x, y, heading (and optionally ground)");
  std::vector<Pose> out;
  for (std::size_t i = 1; i < lines.size(); ++i) {
    if (trim(lines[i]).empty()) continue;
    const auto f = split(lines[i], ',');
    const std::string at = where(csv, i + 1);
    if (f.size() != header.size())
      throw Error("poses", at + ": " + std::to_string(f.size()) + " fields, header has " + std::to_string(header.size()));
    Pose p;
    p.x = parseDouble(trim(f[col["x"]]), "poses", at + ": x");
    p.y = parseDouble(trim(f[col["y"]]), "poses", at + ": y");
    // Strict ranges: a heading beyond one turn either way, or a non-finite coordinate, is a wrong
    // column or unit, not a pose (1e308 would otherwise wrap to some angle).
    const double h = parseDouble(trim(f[col["heading"]]), "poses", at + ": heading");
    const double limit = radians ? 2 * kPi : 360.0;
    if (!(std::fabs(h) <= limit))
      throw Error("poses", at + ": heading " + std::string(trim(f[col["heading"]])) + " is outside " +
                               (radians ? "-2 pi .. 2 pi rad" : "-360 .. 360 deg"));
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) throw Error("poses", at + ": x and y must be finite");
    p.heading_deg = compassDegrees(h, convention, radians);
    p.ground = col.count("ground") ? std::string(trim(f[col["ground"]])) : std::to_string(out.size());
    if (col.count("ground") && !isSafeRelativePath(p.ground))
      throw Error("poses", at + ": ground '" + p.ground + "' must be a relative path without '..'");
    p.source = csv.string();
    p.line = i + 1;
    out.push_back(std::move(p));
  }
  return out;
}

std::vector<Pose> readGpxPoses(const std::filesystem::path& gpx, double min_step_m) {
  const std::string text = readFile(gpx, "poses");
  struct Pt {
    double lat, lon;
    std::size_t index;
  };
  std::vector<Pt> pts;
  const auto attr = [&](std::string_view tag, const char* name, std::size_t index) {
    const std::string key = std::string(name) + "=";
    const std::size_t at = tag.find(key);
    if (at == std::string_view::npos)
      throw Error("poses", gpx.string() + ": track point " + std::to_string(index) + " has no " + name);
    const char quote = tag[at + key.size()];
    const std::size_t end = tag.find(quote, at + key.size() + 1);
    return parseDouble(tag.substr(at + key.size() + 1, end - at - key.size() - 1), "poses",
                       gpx.string() + ": track point " + std::to_string(index) + " " + name);
  };
  for (std::size_t pos = text.find("<trkpt"); pos != std::string::npos; pos = text.find("<trkpt", pos + 6)) {
    const std::size_t end = text.find('>', pos);
    if (end == std::string::npos) throw Error("poses", gpx.string() + ": truncated <trkpt>");
    const std::string_view tag(text.data() + pos, end - pos);
    const std::size_t index = pts.size() + 1;
    pts.push_back({attr(tag, "lat", index), attr(tag, "lon", index), index});
    if (std::abs(pts.back().lat) > 90 || std::abs(pts.back().lon) > 180)
      throw Error("poses", gpx.string() + ": track point " + std::to_string(index) + " is not a WGS84 position");
  }
  if (pts.size() < 2) throw Error("poses", gpx.string() + ": fewer than 2 track points (<trkpt>)");
  const GeographicLib::Geodesic& g = GeographicLib::Geodesic::WGS84();
  std::vector<Pt> kept = {pts[0]};
  for (std::size_t i = 1; i < pts.size(); ++i) {
    double s12 = 0;
    g.Inverse(kept.back().lat, kept.back().lon, pts[i].lat, pts[i].lon, s12);
    if (s12 >= min_step_m) kept.push_back(pts[i]);
  }
  if (kept.size() < 2) throw Error("poses", gpx.string() + ": the track never moves " + formatDouble(min_step_m) + " m");
  std::vector<Pose> out;
  for (std::size_t i = 0; i < kept.size(); ++i) {
    const Pt& a = kept[i + 1 < kept.size() ? i : i - 1];
    const Pt& b = kept[i + 1 < kept.size() ? i + 1 : i];
    double s12 = 0, azi1 = 0, azi2 = 0;
    g.Inverse(a.lat, a.lon, b.lat, b.lon, s12, azi1, azi2);
    Pose p;
    p.x = kept[i].lon;
    p.y = kept[i].lat;
    p.heading_deg = wrap360(i + 1 < kept.size() ? azi1 : azi2);
    p.ground = "trkpt" + std::to_string(kept[i].index);
    p.source = gpx.string();
    p.line = kept[i].index;
    out.push_back(std::move(p));
  }
  return out;
}

}  // namespace cvml::data

namespace cvml::data {
std::vector<Pose> readRobotCarSplitPoses(const std::filesystem::path& root, const std::string& split) {
  if (split == "training") return readRobotCarPoses(root / "training.txt", root / "train_yaw.npy");
  if (split == "validation") return readRobotCarPoses(root / "validation.txt", root / "val_yaw.npy");
  if (split.size() == 5 && split.rfind("test", 0) == 0 && split[4] >= '1' && split[4] <= '9') {
    const int k = split[4] - '0';
    const std::filesystem::path yaw_path = root / "test_yaw.npy";
    if (!std::filesystem::is_regular_file(yaw_path)) throw Error("poses", yaw_path.string() + ": yaw file not found");
    const auto yaw = readNpy1D(yaw_path);
    std::size_t offset = 0;
    std::vector<RobotCarEntry> mine;
    std::size_t total = 0;
    for (int i = 1; std::filesystem::is_regular_file(root / ("test" + std::to_string(i) + "_j.txt")); ++i) {
      const auto entries = readRobotCarList(root / ("test" + std::to_string(i) + "_j.txt"));
      if (i < k) offset += entries.size();
      if (i == k) mine = entries;
      total += entries.size();
    }
    const std::filesystem::path list = root / ("test" + std::to_string(k) + "_j.txt");
    if (!std::filesystem::is_regular_file(list)) throw Error("poses", list.string() + ": list file not found");
    if (yaw.size() != total)
      throw Error("poses", yaw_path.string() + ": " + std::to_string(yaw.size()) +
                               " yaw values for the " + std::to_string(total) + " lines of test1_j.txt, test2_j.txt, ...");
    std::vector<Pose> out;
    for (std::size_t i = 0; i < mine.size(); ++i) {
      const double y = yaw[offset + i];
      if (!std::isfinite(y) || std::abs(y) > kPi + 1e-6)
        throw Error("poses", yaw_path.string() + ": value " + std::to_string(offset + i) + " (for " +
                                 where(list, mine[i].line) + ") is " + formatDouble(y) + ", not a yaw in [-pi, pi]");
      Pose p;
      p.ground = mine[i].ground;
      p.x = mine[i].easting_m;
      p.y = mine[i].northing_m;
      p.heading_deg = compassDegrees(y, YawConvention::kRobotCar, true);
      p.source = list.string();
      p.line = mine[i].line;
      out.push_back(std::move(p));
    }
    return out;
  }
  throw Error("poses", "RobotCar split '" + split + "' is not training, validation or test1..test9");
}
}  // namespace cvml::data
