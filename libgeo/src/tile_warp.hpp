#pragma once
// libgeo-internal: one in-memory tile through GDAL's warper onto a window of an output grid, set
// up as gdalwarp sets it up (GenImgProj transformer, approximated within `error_px` as -et,
// destination alpha as -dstalpha), so that a reprojected mosaic matches gdalwarp's pixels.
//
// Pixel convention: GDAL's (corner (0,0) of the top-left pixel; centres at +0.5).

#include <gdalwarper.h>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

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
  const void* px;  // w*h*bands pixel-interleaved samples of `type`
  GDALDataType type;
  int bands;
  int alpha_band;            // 1-based band of px that is the tile's alpha (0 = none)
  const std::uint8_t* mask;  // w*h (0 = invalid) or nullptr: a per-pixel validity besides alpha
  const double* nodata;      // per band (NaN = none) or nullptr: source nodata, as gdalwarp takes it
  int w, h;
  GeoTransform gt;  // world_from_pixel in crs
  const Crs* crs;
  // Which edges (left, top, right, bottom) count for edge_distance: an edge on the border of the
  // whole mosaic leaves the kernel as short as the whole image would, so it does not.
  std::array<bool, 4> seam_edges{true, true, true, true};
};

// What warpTile produced: samples of the source's type and layout, and how much of each pixel the
// source covers (the warper's destination alpha over its maximum, 0..1) -- empty with dst_nodata,
// where a band's sample equal to dst_nodata[b] is what is not covered (INIT_DEST=NO_DATA, as
// gdalwarp does for a source with nodata).
struct Warped {
  std::vector<std::uint8_t> px;
  std::vector<float> density;
};

// Warps `src` into the W x H window whose world_from_pixel is `dst_gt` in `dst`. dst_nodata: per
// band, or nullptr for a destination alpha (the source's own alpha band when it has one, else an
// extra band). edge_distance (optional, W*H): for each destination pixel centre, its distance in
// source px to the nearest seam edge of the source tile (src.seam_edges; a large value when none
// counts), -1 where it is outside the tile, through the same transformer.
// xscale, yscale > 0: the kernel's scale (destination px per source px; GDAL's XSCALE/YSCALE warp
// options), instead of the one GDAL derives from this window.
void warpTile(const WarpSource& src, const GeoTransform& dst_gt, const Crs& dst, int W, int H, GDALResampleAlg alg,
              double error_px, double xscale, double yscale, const double* dst_nodata, Warped& out,
              std::vector<float>* edge_distance);

}  // namespace cvml::geo::detail
