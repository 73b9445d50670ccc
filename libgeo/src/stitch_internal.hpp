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

// Pixels of one (cropped) tile: every band, pixel-interleaved, as samples of one GDAL data type
// (the tile's own, or the mosaic's --ot: GDAL's conversion, rounded and clamped), and a validity
// mask from the tile's alpha band (alpha > 0) or per-dataset mask band (empty: no such band).
// Nodata values are not in the mask: they are per band, tested on the samples.
struct TileData {
  std::vector<std::uint8_t> px, mask;
  int w = 0, h = 0;
  int type = 1, bands = 0;  // GDALDataType of px; bands per pixel
  std::size_t bytes() const { return px.size() + mask.size(); }
};

// Decodes the (cropped) tile into samples of `type` (GDT_Unknown = the tile's own):
// cvml::Error("stitch", ...) naming it when it cannot.
std::shared_ptr<TileData> decodeTile(const StitchTile& t, GDALDataType type = GDT_Unknown);

// `value` as GDAL's RasterIO converts it into `type` (rounded to nearest and clamped for integers).
double convertedTo(double value, GDALDataType type);
// Whether `value` is one a sample of `type` can hold exactly (NaN: floating-point types only).
bool representable(double value, GDALDataType type);

// Pixel sizes equal to 1e-9 (relative).
inline bool sameSize(double a, double b) {
  return std::abs(a - b) <= 1e-9 * std::abs(b);
}

}  // namespace cvml::geo::detail
