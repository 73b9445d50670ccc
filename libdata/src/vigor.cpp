#include "cvml/data/vigor.hpp"

#include <cmath>
#include <cstdio>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml::data {

const std::array<VigorCity, 4>& vigorCities() {
  // Corrected resolutions per city (SliceMatch's corrected labels; ../shared/data/README.md).
  static const std::array<VigorCity, 4> kCities = {
      {{"NewYork", 0.113248}, {"Seattle", 0.100817}, {"SanFrancisco", 0.118141}, {"Chicago", 0.111262}}};
  return kCities;
}

const VigorCity* findVigorCity(std::string_view name) {
  for (const auto& c : vigorCities())
    if (name == c.name) return &c;
  return nullptr;
}

std::optional<VigorPanoName> parseVigorPanoName(std::string_view name) {
  // "<panoid>,<lat>,<lon>,.jpg" -- the panoid itself never contains a comma.
  const auto f = split(name, ',');
  if (f.size() != 4 || f[0].empty() || f[3] != ".jpg") return std::nullopt;
  VigorPanoName out;
  out.panoid = std::string(f[0]);
  if (!tryParseDouble(f[1], out.position.lat_deg) || !tryParseDouble(f[2], out.position.lon_deg)) return std::nullopt;
  return out;
}

std::optional<geo::LatLon> parseVigorSatelliteName(std::string_view name) {
  constexpr std::string_view kPrefix = "satellite_", kSuffix = ".png";
  if (!startsWith(name, kPrefix) || !endsWith(name, kSuffix)) return std::nullopt;
  const auto body = name.substr(kPrefix.size(), name.size() - kPrefix.size() - kSuffix.size());
  const auto f = split(body, '_');
  geo::LatLon p;
  if (f.size() != 2 || !tryParseDouble(f[0], p.lat_deg) || !tryParseDouble(f[1], p.lon_deg)) return std::nullopt;
  return p;
}

namespace {
void checkName(std::string_view name, const std::filesystem::path& path, std::size_t ln) {
  if (name.find('/') != std::string_view::npos || name.find('\\') != std::string_view::npos || name == "." ||
      name == "..")
    throw Error("vigor", where(path, ln) + ": '" + std::string(name) + "' must be a plain file name (no path)");
}
}  // namespace

std::vector<VigorLine> readVigorSplitFile(const std::filesystem::path& path) {
  const auto lines = readLines(path, "vigor");
  std::vector<VigorLine> out;
  out.reserve(lines.size());
  for (std::size_t i = 0; i < lines.size(); ++i) {
    const std::size_t ln = i + 1;
    if (trim(lines[i]).empty()) continue;
    const auto f = splitWhitespace(lines[i]);
    if (f.size() != 13)
      throw Error("vigor", where(path, ln) + ": expected 13 fields (panorama and 4 x satellite r c), got " +
                               std::to_string(f.size()));
    VigorLine v;
    checkName(f[0], path, ln);
    v.panorama = std::string(f[0]);
    for (int k = 0; k < 4; ++k) {
      const auto sat = f[1 + 3 * k];
      checkName(sat, path, ln);
      v.pairs[k].satellite = std::string(sat);
      v.pairs[k].r =
          parseDouble(f[2 + 3 * k], "vigor", where(path, ln) + ": field " + std::to_string(3 + 3 * k) + " (r)");
      v.pairs[k].c =
          parseDouble(f[3 + 3 * k], "vigor", where(path, ln) + ": field " + std::to_string(4 + 3 * k) + " (c)");
    }
    v.text = std::string(trim(lines[i]));
    v.line = ln;
    out.push_back(std::move(v));
  }
  if (out.empty()) throw Error("vigor", path.string() + ": no panorama lines (an empty split file)");
  return out;
}

std::vector<std::string> readVigorSatelliteList(const std::filesystem::path& path) {
  const auto lines = readLines(path, "vigor");
  std::vector<std::string> out;
  out.reserve(lines.size());
  for (std::size_t i = 0; i < lines.size(); ++i) {
    const auto name = trim(lines[i]);
    if (name.empty()) continue;
    checkName(name, path, i + 1);
    out.emplace_back(name);
  }
  if (out.empty()) throw Error("vigor", path.string() + ": no satellite names (an empty list)");
  return out;
}

namespace {
std::string oneDecimal(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.1f", v);
  return buf;
}
}  // namespace

std::string formatVigorSplitLine(const std::string& panorama, const std::array<VigorPair, 4>& pairs) {
  std::string l = panorama;
  for (const VigorPair& p : pairs) l += " " + p.satellite + " " + oneDecimal(p.r) + " " + oneDecimal(p.c);
  return l + "\n";
}

std::string formatVigorSatelliteList(const std::vector<std::string>& names) {
  std::string out;
  for (const std::string& n : names) out += n + "\n";
  return out;
}

std::filesystem::path vigorSamplesPath(const std::filesystem::path& split_file) {
  return split_file.parent_path() / (split_file.stem().string() + ".samples.csv");
}

std::string formatVigorSamplesCsv(const std::vector<VigorSample>& samples) {
  std::string out = "panorama,satellite,kind,r,c,city\n";
  for (const VigorSample& s : samples)
    out += csvField(s.panorama) + "," + csvField(s.satellite) + "," +
           (s.kind == VigorKind::kPositive ? "positive" : "semi_positive") + "," + formatDouble(s.r) + "," +
           formatDouble(s.c) + "," + csvField(s.city) + "\n";
  return out;
}

std::vector<VigorSample> readVigorSamplesCsv(const std::filesystem::path& path) {
  const CsvTable t = CsvTable::read(path, "vigor");
  t.require({"panorama", "satellite", "kind", "r", "c", "city"});
  std::vector<VigorSample> out;
  out.reserve(t.rows());
  for (std::size_t row = 0; row < t.rows(); ++row) {
    VigorSample s;
    s.line = t.line(row);
    s.panorama = t.text(row, "panorama");
    s.satellite = t.text(row, "satellite");
    checkName(s.panorama, path, s.line);
    checkName(s.satellite, path, s.line);
    const std::string kind = t.text(row, "kind");
    if (kind == "positive") {
      s.kind = VigorKind::kPositive;
    } else if (kind == "semi_positive") {
      s.kind = VigorKind::kSemiPositive;
    } else {
      throw Error("vigor", t.where(row) + ": kind '" + kind + "' is neither positive nor semi_positive");
    }
    s.r = t.number(row, "r");
    s.c = t.number(row, "c");
    s.city = t.text(row, "city");
    if (!findVigorCity(s.city)) throw Error("vigor", t.where(row) + ": unknown VIGOR city '" + s.city + "'");
    out.push_back(std::move(s));
  }
  return out;
}

VigorPair offsetFromNames(const geo::LatLon& pano, const geo::LatLon& satellite_centre, double metres_per_pixel) {
  const geo::Vec2 p = geo::mercatorFromWgs84(pano);
  const geo::Vec2 s = geo::mercatorFromWgs84(satellite_centre);
  const double k = std::cos(satellite_centre.lat_deg * geo::kDegToRad) / metres_per_pixel;
  VigorPair out;
  out.r = (s.y - p.y) * k;
  out.c = (s.x - p.x) * k;
  return out;
}

}  // namespace cvml::data
