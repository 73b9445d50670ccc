// Tile names against --pattern templates (utm-en, static, xyz, "{x0}_{y0}.png", ...) and the
// georeference they imply. The input's first line is the pattern, its second the tile's path
// (restricted to characters a file name can hold), its third byte-flags for --zoom/--resolution.
#include <cctype>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <vector>

#include "cvml/geo/gdal_support.hpp"
#include "cvml/geo/stitch.hpp"
#include "fuzz_support.hpp"

namespace {
std::string tinyPng() {
  std::vector<unsigned char> buf;
  cv::imencode(".png", cv::Mat(8, 8, CV_8UC3, cv::Scalar(10, 20, 30)), buf);
  return std::string(buf.begin(), buf.end());
}
}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  cvml::geo::initGdal();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  static const std::string png = tinyPng();
  const std::string in(reinterpret_cast<const char*>(data), size);
  const std::size_t a = in.find('\n');
  if (a == std::string::npos) return 0;
  const std::size_t b = in.find('\n', a + 1);
  const std::string pattern = in.substr(0, a);
  std::string name = in.substr(a + 1, b == std::string::npos ? std::string::npos : b - a - 1);
  const unsigned flags = b != std::string::npos && b + 1 < in.size() ? static_cast<unsigned char>(in[b + 1]) : 0;
  std::string clean;
  for (char c : name)
    if (std::isalnum(static_cast<unsigned char>(c)) || std::string("_.,-+{}*/").find(c) != std::string::npos)
      clean += c;
  while (!clean.empty() && clean.front() == '/') clean.erase(0, 1);
  if (clean.empty() || clean.size() > 200 || clean.find("..") != std::string::npos ||
      clean.find("//") != std::string::npos || clean.back() == '/')
    return 0;
  const auto dir = cvml::fuzz::scratch() / "named";
  std::filesystem::remove_all(dir);
  cvml::fuzz::put("named/" + clean + ".png", png);
  cvml::geo::StitchOptions o;
  o.input = dir;
  o.recursive = true;
  o.output = cvml::fuzz::scratch() / "m.tif";
  o.pattern = pattern;
  o.src_crs = flags & 1 ? "EPSG:32630" : "";
  if (flags & 2) o.zoom = static_cast<int>(flags >> 3);
  if (flags & 4) o.resolution = 0.15;
  cvml::fuzz::expectParsedOrError([&] {
    std::vector<std::string> skipped;
    o.check();
    cvml::geo::discoverTiles(o, &skipped);
  });
  return 0;
}
