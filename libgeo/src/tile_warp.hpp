#pragma once
// libgeo-internal: one in-memory tile through GDAL's warper onto a window of an output grid, set
// up as gdalwarp sets it up (GenImgProj transformer, approximated within `error_px` as -et,
// destination alpha as -dstalpha), so that a reprojected mosaic matches gdalwarp's pixels.
//
// Pixel convention: GDAL's (corner (0,0) of the top-left pixel; centres at +0.5).

#include <cstdint>
#include <string>
#include <vector>

#include <gdalwarper.h>

#include "cvml/geo/affine.hpp"
#include "cvml/geo/crs.hpp"

namespace cvml::geo::detail {

// "near", "bilinear", "cubic", "cubicspline", "lanczos", "average", "rms", "mode", "max", "min",
// "med", "q1", "q3", "sum" (gdalwarp's -r names). Throws cvml::Error("stitch", ...) otherwise.
GDALResampleAlg resampleAlgorithm(const std::string& name);

// Half-width of the resampling kernel in source pixels at scale 1 (near: 0.5, bilinear: 1,
// cubic: 2, lanczos: 3, area methods: 1). It widens by the down-sampling factor.
double kernelRadius(GDALResampleAlg alg);

// Where a w x h tile with georeference `src_gt` in `src` lands in `dst`, as gdalwarp would
// suggest it (GDALSuggestedWarpOutput2): extent in dst units and a square pixel size.
struct WarpSuggestion {
  double min_x, min_y, max_x, max_y;
  double resolution;
};
WarpSuggestion suggestWarp(int w, int h, const GeoTransform& src_gt, const Crs& src, const Crs& dst);

struct WarpSource {
  const std::uint8_t* rgb;   // w*h*3 interleaved
  const std::uint8_t* mask;  // w*h (0 = invalid) or nullptr
  int w, h;
  GeoTransform gt;           // world_from_pixel in crs
  const Crs* crs;
};

// Warps `src` into the W x H window whose world_from_pixel is `dst_gt` in `dst`.
// rgba: W*H*4 bytes (R, G, B, alpha = the warper's source density, 0 = not covered).
// edge_distance (optional, W*H): for each destination pixel centre, its distance in source px to
// the nearest edge of the source tile (negative outside), through the same transformer.
void warpTile(const WarpSource& src, const GeoTransform& dst_gt, const Crs& dst, int W, int H, GDALResampleAlg alg,
              double error_px, std::vector<std::uint8_t>& rgba, std::vector<float>* edge_distance);

}  // namespace cvml::geo::detail
