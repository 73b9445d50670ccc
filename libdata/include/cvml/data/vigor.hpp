#pragma once
// VIGOR (Zhu et al., CVPR 2021) split files, names and geometry, as released (and as corrected by
// the SliceMatch authors: files named *__corrected.txt).
//
// Split line (same_area_balanced_{train,test}.txt, pano_label_balanced.txt): 13 space-separated
// fields  pano sat0 r0 c0 sat1 r1 c1 sat2 r2 c2 sat3 r3 c3
//   - sat0 is the positive (the panorama lies in its central quarter), sat1..3 semi-positives;
//   - (r, c) are pixel offsets in the 640 x 640 satellite image: the panorama stands at
//       row = 320 + r,  col = 320 - c   (pixel-corner frame, see cvml/geo/affine.hpp)
//     so r ~ (northing of image centre - northing of panorama) / m_per_px and
//        c ~ (easting of image centre - easting of panorama) / m_per_px.
// Names: panorama "<panoid>,<lat>,<lon>,.jpg", satellite "satellite_<lat>_<lon>.png" (WGS84 deg,
// the satellite image's centre; both rounded, so they reproduce the labels to a few pixels).

#include <array>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "cvml/common/enum_names.hpp"
#include "cvml/geo/web_mercator.hpp"

namespace cvml::data {

inline constexpr int kVigorSatelliteSizePx = 640;
// The resolution the original release assumed for every city (m/px at 640 px).
inline constexpr double kVigorOriginalMetresPerPixel = 0.114;
// Half-width, in original-resolution pixels, of the "central quarter" that defines a positive.
inline constexpr double kVigorPositiveHalfWidthPx = 160.0;

struct VigorCity {
  const char* name;         // folder name: "NewYork", ...
  double metres_per_pixel;  // corrected ground resolution of the 640 px satellite images
};
// In the seed's order: New York, Seattle, San Francisco, Chicago.
const std::array<VigorCity, 4>& vigorCities();
// nullptr for an unknown name.
const VigorCity* findVigorCity(std::string_view name);

struct VigorPanoName {
  std::string panoid;
  geo::LatLon position;
};
// Parses "<panoid>,<lat>,<lon>,.jpg"; nullopt when the name does not follow the pattern.
std::optional<VigorPanoName> parseVigorPanoName(std::string_view name);
// Parses "satellite_<lat>_<lon>.png" (the image centre).
std::optional<geo::LatLon> parseVigorSatelliteName(std::string_view name);

struct VigorPair {
  std::string satellite;  // satellite image file name
  double r = 0.0;         // row offset, pixels (see header comment)
  double c = 0.0;         // column offset, pixels
};

enum class VigorKind { kPositive, kSemiPositive };
// Which label files: the SliceMatch-corrected *__corrected.txt (per-city m/px) or the release's
// original ones (0.114 m/px everywhere).
enum class VigorLabels { kCorrected, kOriginal };
inline constexpr EnumNames<VigorLabels, 2> kVigorLabelsNames{
    {{"corrected", VigorLabels::kCorrected}, {"original", VigorLabels::kOriginal}}};

struct VigorLine {
  std::string panorama;            // panorama file name
  std::array<VigorPair, 4> pairs;  // [0] positive, [1..3] semi-positives
  std::string text;                // the line exactly as read (written back unchanged)
  std::size_t line = 0;            // 1-based line number
};

// Reads a split file. Every line must have 13 fields, numeric offsets and names without path
// separators; errors name file and line (cvml::Error "vigor"). A file without any line is an error.
std::vector<VigorLine> readVigorSplitFile(const std::filesystem::path& path);
// Reads satellite_list.txt (one file name per line; an empty list is an error).
std::vector<std::string> readVigorSatelliteList(const std::filesystem::path& path);

// Writers, beside their readers (cvml-synth's VIGOR tree and cvml-split call these):
// one split line with '\n': the panorama, then each pair's satellite, r and c with one decimal, as
// the release writes its whole-pixel offsets ("-68.0"); it reads back through readVigorSplitFile
// to the same names and (one-decimal) offsets.
std::string formatVigorSplitLine(const std::string& panorama, const std::array<VigorPair, 4>& pairs);
// satellite_list.txt's text: one name per line.
std::string formatVigorSatelliteList(const std::vector<std::string>& names);

// The samples table cvml-split writes beside every split file it writes (<stem>.samples.csv; the
// loader reads each line's city from it): one row per panorama-satellite pair the split offers,
//   panorama,satellite,kind,r,c,city
// with RFC 4180 quoting (panorama names hold commas); kind "positive" or "semi_positive"; r, c the
// split line's offsets (shortest round-trip decimals); city one of vigorCities().
struct VigorSample {
  std::string panorama;
  std::string satellite;
  VigorKind kind = VigorKind::kPositive;
  double r = 0.0, c = 0.0;
  std::string city;
  std::size_t line = 0;  // 1-based line in the file (0 when not read from one)
};
// <dir>/<stem>.samples.csv for the split file <dir>/<stem>.txt.
std::filesystem::path vigorSamplesPath(const std::filesystem::path& split_file);
std::string formatVigorSamplesCsv(const std::vector<VigorSample>& samples);
// Every row checked: names plain file names, kind and city known, offsets finite; errors name
// file:line (cvml::Error "vigor").
std::vector<VigorSample> readVigorSamplesCsv(const std::filesystem::path& path);

// Panorama pixel (x = col, y = row) in its 640 px satellite image.
inline geo::Vec2 panoPixelInSatellite(const VigorPair& p) {
  return {kVigorSatelliteSizePx / 2.0 - p.c, kVigorSatelliteSizePx / 2.0 + p.r};
}
// The (r, c) offsets implied by the names: local east/north ground metres between the image centre
// and the panorama (Web Mercator difference times cos(latitude of the image centre)) over
// `metres_per_pixel`.
VigorPair offsetFromNames(const geo::LatLon& pano, const geo::LatLon& satellite_centre, double metres_per_pixel);
// The bound on |r| and |c| of a positive at a city's resolution: 160 * 0.114 / m_per_px.
inline double vigorPositiveLimitPx(double metres_per_pixel) {
  return kVigorPositiveHalfWidthPx * kVigorOriginalMetresPerPixel / metres_per_pixel;
}

}  // namespace cvml::data
