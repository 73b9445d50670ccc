#include "cvml/data/poses.hpp"

#include <expat.h>

#include <cctype>
#include <cmath>
#include <limits>
#include <map>
#include <memory>
#include <string_view>
#include <type_traits>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "cvml/data/robotcar.hpp"
#include "cvml/geo/geodesic.hpp"

namespace cvml::data {

namespace {
constexpr double kPi = 3.14159265358979323846;
double wrap360(double d) {
  d = std::fmod(d, 360.0);
  return d < 0 ? d + 360.0 : d;
}
}  // namespace

YawConvention parseYawConvention(const std::string& name) {
  return parseEnum(kYawConventionNames, name, "poses", "yaw convention");
}

double compassDegrees(double value, YawConvention convention, bool radians) {
  const double deg = radians ? value * 180.0 / kPi : value;
  switch (convention) {
    case YawConvention::kRobotCar:
      return wrap360(deg - 90.0);  // west (270) at 0, clockwise
    case YawConvention::kCompass:
      return wrap360(deg);
    case YawConvention::kEnu:
      return wrap360(90.0 - deg);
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
  const CsvTable t = CsvTable::read(csv, "poses");
  t.require({"x", "y", "heading"});
  const bool has_ground = t.has("ground");
  std::vector<Pose> out;
  for (std::size_t r = 0; r < t.rows(); ++r) {
    const std::string at = t.where(r);
    Pose p;
    p.x = t.number(r, "x");
    p.y = t.number(r, "y");
    // Strict ranges: a heading beyond one turn either way is a wrong column or unit, not a pose
    // (1e308 would otherwise wrap to some angle).
    const double h = t.number(r, "heading");
    const double limit = radians ? 2 * kPi : 360.0;
    if (!(std::fabs(h) <= limit))
      throw Error("poses", at + ": heading " + t.text(r, "heading") + " is outside " +
                               (radians ? "-2 pi .. 2 pi rad" : "-360 .. 360 deg"));
    p.heading_deg = compassDegrees(h, convention, radians);
    p.ground = has_ground ? t.text(r, "ground") : std::to_string(out.size());
    if (has_ground && !isSafeRelativePath(p.ground))
      throw Error("poses", at + ": ground '" + p.ground + "' must be a relative path without '..'");
    p.source = csv.string();
    p.line = t.line(r);
    out.push_back(std::move(p));
  }
  return out;
}

namespace {

// GPX track points as the XML says them: the track and segment they belong to, and their line.
struct GpxPoint {
  double lat = 0, lon = 0;
  std::size_t index = 0;    // 1-based, over the whole file
  std::size_t line = 0;     // the line of its <trkpt> tag
  std::size_t segment = 0;  // one number per <trkseg> (a <trk> without one is its own segment)
};

struct GpxParse {
  const std::filesystem::path* path = nullptr;
  XML_Parser parser = nullptr;
  std::vector<GpxPoint> points;
  std::size_t segment = 0;
  bool in_track = false;
  std::string error;  // first error, "file:line: ..."

  void fail(const std::string& why) {
    if (error.empty()) error = where(*path, XML_GetCurrentLineNumber(parser)) + ": " + why;
    XML_StopParser(parser, XML_FALSE);
  }
};

// "gpx:trkpt" or "trkpt" -> "trkpt" (GPX files use a default namespace or a prefix).
std::string_view localName(const XML_Char* name) {
  std::string_view n(name);
  const std::size_t colon = n.rfind(':');
  return colon == std::string_view::npos ? n : n.substr(colon + 1);
}

void XMLCALL gpxStart(void* user, const XML_Char* name, const XML_Char** attrs) {
  auto& st = *static_cast<GpxParse*>(user);
  const std::string_view tag = localName(name);
  if (tag == "trk") {
    st.in_track = true;
    ++st.segment;
  } else if (tag == "trkseg") {
    ++st.segment;
  } else if (tag == "trkpt") {
    GpxPoint p;
    p.index = st.points.size() + 1;
    p.line = XML_GetCurrentLineNumber(st.parser);
    p.segment = st.segment;
    bool has_lat = false, has_lon = false;
    for (const XML_Char** a = attrs; *a; a += 2) {
      const std::string_view key = localName(a[0]);
      if (key != "lat" && key != "lon") continue;
      double v = 0;
      if (!tryParseDouble(trim(a[1]), v) || !std::isfinite(v))
        return st.fail("track point " + std::to_string(p.index) + ": " + std::string(key) + "=\"" + a[1] +
                       "\" is not a number");
      (key == "lat" ? p.lat : p.lon) = v;
      (key == "lat" ? has_lat : has_lon) = true;
    }
    if (!has_lat || !has_lon)
      return st.fail("track point " + std::to_string(p.index) + " has no " + (has_lat ? "lon" : "lat"));
    if (std::abs(p.lat) > 90 || std::abs(p.lon) > 180)
      return st.fail("track point " + std::to_string(p.index) + " (lat " + formatDouble(p.lat) + ", lon " +
                     formatDouble(p.lon) + ") is not a WGS84 position");
    st.points.push_back(p);
  }
}

void XMLCALL gpxEnd(void* user, const XML_Char* name) {
  auto& st = *static_cast<GpxParse*>(user);
  const std::string_view tag = localName(name);
  if (tag == "trk") st.in_track = false;
  if (tag == "trk" || tag == "trkseg") ++st.segment;  // points after it (malformed) start another
}

}  // namespace

std::vector<Pose> readGpxPoses(const std::filesystem::path& gpx, double min_step_m) {
  const std::string text = readFile(gpx, "poses");
  GpxParse st;
  st.path = &gpx;
  std::unique_ptr<std::remove_pointer_t<XML_Parser>, void (*)(XML_Parser)> parser(XML_ParserCreate(nullptr),
                                                                                  XML_ParserFree);
  if (!parser) throw Error("poses", gpx.string() + ": cannot start the XML parser (out of memory)");
  st.parser = parser.get();
  XML_SetUserData(st.parser, &st);
  XML_SetElementHandler(st.parser, gpxStart, gpxEnd);
  if (text.size() > static_cast<std::size_t>(std::numeric_limits<int>::max()))
    throw Error("poses", gpx.string() + ": larger than 2 GB");
  if (XML_Parse(st.parser, text.data(), static_cast<int>(text.size()), XML_TRUE) != XML_STATUS_OK) {
    if (!st.error.empty()) throw Error("poses", st.error);
    throw Error("poses", where(gpx, XML_GetCurrentLineNumber(st.parser)) + ": not valid XML (" +
                             XML_ErrorString(XML_GetErrorCode(st.parser)) + ")");
  }
  if (st.points.size() < 2) throw Error("poses", gpx.string() + ": fewer than 2 track points (<trkpt>)");

  // Per segment: drop points within min_step_m of the previous kept one, then the heading of each
  // point is the bearing to the next kept point of the same segment (the last one: the bearing of
  // arrival from the one before). Headings never cross a segment or track boundary.
  std::vector<Pose> out;
  std::size_t dropped_segments = 0;
  for (std::size_t first = 0; first < st.points.size();) {
    std::size_t last = first;
    while (last < st.points.size() && st.points[last].segment == st.points[first].segment) ++last;
    std::vector<GpxPoint> kept = {st.points[first]};
    for (std::size_t i = first + 1; i < last; ++i) {
      if (geo::geodesicInverse({kept.back().lat, kept.back().lon}, {st.points[i].lat, st.points[i].lon}).distance_m >=
          min_step_m)
        kept.push_back(st.points[i]);
    }
    first = last;
    if (kept.size() < 2) {
      ++dropped_segments;
      log::warn("poses: {}: the track segment there never moves {} m: no heading, its points are left out",
                where(gpx, kept.front().line), formatDouble(min_step_m));
      continue;
    }
    for (std::size_t i = 0; i < kept.size(); ++i) {
      const bool has_next = i + 1 < kept.size();
      const GpxPoint& a = kept[has_next ? i : i - 1];
      const GpxPoint& b = kept[has_next ? i + 1 : i];
      const geo::GeodesicLine l = geo::geodesicInverse({a.lat, a.lon}, {b.lat, b.lon});
      const double azi1 = l.azimuth1_deg, azi2 = l.azimuth2_deg;
      Pose p;
      p.x = kept[i].lon;
      p.y = kept[i].lat;
      p.heading_deg = wrap360(has_next ? azi1 : azi2);
      p.ground = "trkpt" + std::to_string(kept[i].index);
      p.source = gpx.string();
      p.line = kept[i].line;
      out.push_back(std::move(p));
    }
  }
  if (out.empty()) throw Error("poses", gpx.string() + ": no track segment moves " + formatDouble(min_step_m) + " m");
  return out;
}

}  // namespace cvml::data

namespace cvml::data {
std::vector<std::filesystem::path> robotCarSplitFiles(const std::filesystem::path& root, const std::string& split) {
  if (split == "training") return {root / "training.txt", root / "train_yaw.npy"};
  if (split == "validation") return {root / "validation.txt", root / "val_yaw.npy"};
  std::vector<std::filesystem::path> files;  // test<k>: every test list (the yaw file spans them all)
  for (int i = 1; std::filesystem::is_regular_file(root / ("test" + std::to_string(i) + "_j.txt")); ++i)
    files.push_back(root / ("test" + std::to_string(i) + "_j.txt"));
  files.push_back(root / "test_yaw.npy");
  return files;
}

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
      throw Error("poses", yaw_path.string() + ": " + std::to_string(yaw.size()) + " yaw values for the " +
                               std::to_string(total) + " lines of test1_j.txt, test2_j.txt, ...");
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

PoseFile readPoseFile(const std::filesystem::path& path, const std::string& crs, YawConvention convention,
                      std::optional<bool> radians) {
  std::string ext = path.extension().string();
  for (char& ch : ext) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  PoseFile out;
  if (ext == ".gpx") {
    out.poses = readGpxPoses(path);
    out.crs = crs.empty() ? "EPSG:4326" : crs;
  } else if (ext == ".csv") {
    out.poses = readCsvPoses(path, convention, radians.value_or(convention == YawConvention::kRobotCar));
    out.crs = crs.empty() ? "EPSG:" + std::to_string(kRobotCarEpsg) : crs;
  } else {
    throw Error("sample", path.string() + ": pose files must be .csv or .gpx (use --split robotcar for lists)");
  }
  return out;
}

}  // namespace cvml::data
