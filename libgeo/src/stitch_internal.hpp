#pragma once
// libgeo-internal pieces shared by the cvml-stitch sources (stitch_sources.cpp: tiles and their
// georeference; stitch_register.cpp: registration; stitch.cpp: grid, placement, mosaic, report).

#include <gdal_priv.h>

#include <cmath>
#include <cstdint>
#include <memory>
#include <vector>

#include "cvml/geo/stitch.hpp"

namespace cvml::geo::detail {

struct Opened {
  GDALDataset* ds = nullptr;
  ~Opened() {
    if (ds) GDALClose(ds);
  }
};

// Pixels of one (cropped) tile: RGB interleaved + validity (alpha/nodata), or empty mask.
struct TileData {
  std::vector<std::uint8_t> rgb, mask;
  int w = 0, h = 0;
};

// Decodes the (cropped) tile: cvml::Error("stitch", ...) naming it when it cannot.
std::shared_ptr<TileData> decodeTile(const StitchTile& t);

// Pixel sizes equal to 1e-9 (relative).
inline bool sameSize(double a, double b) { return std::abs(a - b) <= 1e-9 * std::abs(b); }

}  // namespace cvml::geo::detail
