// Registration accuracy: cvml's global robust solve vs the seed's serpentine chain, on the same
// misregistered tiles. Prints RMS error of the recovered offsets (px, common translation
// removed) for both, and their ratio.
//   cvml-bench-stitch-register TILES_DIR  (utm-en tiles + truth.csv from cvml-synth --misregister)
#include <cmath>
#include <cstdio>
#include <map>

#include "cvml/common/text.hpp"
#include "cvml/geo/stitch.hpp"

using namespace cvml;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: cvml-bench-stitch-register TILES_DIR\n");
    return 2;
  }
  geo::StitchOptions o;
  o.input = argv[1];
  o.output = "unused.tif";
  o.pattern = "utm-en";
  o.src_crs = "EPSG:32630";
  o.zoom = 20;
  std::vector<std::string> skipped;
  const auto tiles = geo::discoverTiles(o, &skipped);
  std::map<std::string, geo::Vec2> truth;
  const auto lines = readLines(o.input / "truth.csv", "bench");
  for (std::size_t i = 1; i < lines.size(); ++i) {
    const auto f = split(lines[i], ',');
    truth[std::string(f[0])] = {parseDouble(f[10], "b", "x"), parseDouble(f[11], "b", "y")};
  }
  double rms[2];
  for (int chain = 0; chain < 2; ++chain) {
    const auto c = geo::registerTiles(tiles, 10.0, 2, nullptr, chain == 1);
    geo::Vec2 mean{0, 0};
    for (std::size_t i = 0; i < tiles.size(); ++i)
      mean = mean + (1.0 / tiles.size()) * (c[i] - truth.at(tiles[i].name));
    double s2 = 0;
    for (std::size_t i = 0; i < tiles.size(); ++i) {
      const geo::Vec2 e = c[i] - truth.at(tiles[i].name) - mean;
      s2 += e.x * e.x + e.y * e.y;
    }
    rms[chain] = std::sqrt(s2 / (2 * tiles.size()));
    std::printf("{\"what\": \"%s\", \"tiles\": %zu, \"rms_error_px\": %.3f}\n",
                chain ? "serpentine chain (the seed's)" : "cvml global robust least squares", tiles.size(), rms[chain]);
  }
  std::printf("{\"chain_error_over_global_error\": %.2f}\n", rms[1] / rms[0]);
  return 0;
}
