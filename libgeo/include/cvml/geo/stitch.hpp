#pragma once
// Raw satellite tiles -> one continuous, georeferenced, seamless GeoTIFF mosaic (cvml-stitch).
//
// Georeference of each tile, first found wins:
//   1. embedded (GeoTIFF tags, or anything GDAL reads: .aux.xml; world file .pgw/.jgw/.tfw/.wld
//      with a .prj beside it, or --src-crs);
//   2. the --index CSV: file + crs,gt0..gt5 (cvml-synth's truth.csv) | crs,cx,cy,resolution
//      (north-up, centre) | crs,x0,y0,resolution (north-up, corner) | lat,lon,zoom[,scale]
//      (Static-Maps centre);
//   3. a name pattern: utm-en  <E>_<N>.<ext>: a Web Mercator image at --zoom (x --scale) centred on
//                              the point (E, N) of --src-crs (the seed's tiles; Static-Maps
//                              convention), or with --resolution a north-up image in --src-crs;
//                      static  satellite_<lat>_<lon>.<ext>: Static-Maps image, --zoom, --scale;
//                      xyz     <z>/<x>/<y>.<ext>: slippy-map tile, 256 x --scale px, EPSG:3857;
//      or a template with named numeric fields, e.g. "tile_{x0}_{y0}.png" (top-left corner in
//      --src-crs, --resolution), "{lat},{lon}.jpg" (Static-Maps centre, --zoom), "{e}_{n}_{*}.png",
//      "{z}/{x}/{y}.png"; {*} matches anything; a '/' makes it match the end of the path.
//   (--index rows may say crs "local": tiles positioned in a local frame, with no CRS; --gcp
//   georeferences the mosaic.)
// --crop-* removes rows/columns (a provider's logo strip) and moves the georeference with them.
// --gcp FILE: CSV with a header naming col,row,x,y (optional tile, name): pixel (col, row) of the
// mosaic -- or of `tile`, when given (cropped tile pixels; pixel-corner convention, so a pixel's
// centre is col + 0.5) -- shows the point (x, y) of --gcp-crs (default: the tiles' CRS). A
// least-squares affine fit (libgeo fitAffine; rotation allowed) replaces the mosaic's
// georeference; its residuals go in the report and outliers (> 3x the median residual) are warned.
// Tiles must not need reprojection.
//
// Grid: --dst-crs (default: the tiles' common CRS; tiles in several CRSs need it), pixel size --tr
// (default: the finest of the tiles already in the output CRS -- tiles of different sizes need
// --resample -- or, when every tile is reprojected, the finest of gdalwarp's suggestions
// (GDALSuggestedWarpOutput2) for each source grid as a whole: tiles of one CRS and pixel size,
// i.e. gdalwarp's grid for the uncut image), north-up; bounds = union of the tiles (reprojected:
// of those suggestions), cut to --bbox (in the output CRS). When the first tile is already in the
// output CRS at the output pixel size, the grid's origin lies on its pixel grid (no resampling
// anywhere for aligned tiles); otherwise it is the bounds' top-left corner (with --bbox and --tr:
// gdalwarp's -te/-tr grid, the size rounded to the nearest pixel as gdalwarp does).
// Geotransforms with rotation terms are accepted: such tiles are always warped.
// Placement per tile: "copy" (output CRS and pixel size, integer offset: bytes copied), "shift"
// (sub-pixel offset, e.g. after --register: bilinear translation), "warp" (anything else: GDAL's
// warper with --resample, default bilinear, transformer approximated within --warp-error px like
// gdalwarp's -et). A warped tile's pixels within the kernel's reach of its own edge are
// incomplete; feathering gives them no weight where another tile covers the same place, so a
// mosaic of overlapping tiles reprojects as the whole image would.
// Registration: phase correlation (OpenCV) on every pair overlapping >= 64 x 64 px, then one
// least-squares solve of all tile corrections with a weak prior to the nominal positions,
// re-weighted (Huber, IRLS) so that bad pairs lose their pull. A global translation is not
// observable from content: the solution is shifted so that the median correction is zero, i.e.
// anchored to the tiles that agree with their georeference (one misplaced tile moves alone).
// Tiles no pair links keep their nominal position, with a warning and a list in the report.
// A "shift" placement repeats a tile's edge pixels within half a pixel of its edge (no hole rows).
// Samples: the mosaic keeps the tiles' data type (any of GDAL's real types, 8 to 64 bits, integer
// or floating point; --ot converts, as gdal_translate -ot: rounded and clamped), their bands (all
// of them; colour interpretation and descriptions of the first tile) and band 1's palette. Tiles
// of different types, band counts, alpha bands or palettes are refused (one line naming both).
// Validity: a source sample is data unless its pixel's alpha is 0 (alpha band), its per-dataset
// mask is 0, it equals its band's nodata (the file's, or --src-nodata), or it is NaN. Nodata is
// per band, as in gdalbuildvrt's VRT (each band is composited on its own); nodata never enters
// blending, feathering, registration or resampling (GDAL's warper gets it as source nodata).
// What the mosaic marks where nothing valid lands, per band:
//   - an alpha band in the tiles: alpha 0 (and 0 in every band) -- the alpha band stays a band;
//   - nodata in the tiles or --dst-nodata: the nodata value (--dst-nodata, or the first tile's;
//     GeoTIFF keeps one value for all bands);
//   - otherwise: 0 in an internal mask band (GDAL's per-dataset mask), samples 0.
// A palette's indices are not quantities: palette mosaics take no feathering and are resampled
// "near" only (a sub-pixel shift goes through GDAL's warper as nearest neighbour).
// Blending: last (later tiles win, as gdalbuildvrt), first, or feather (weights grow with the
// distance to each tile's edge, so seams vanish).
// Streaming: strips of output rows; tiles are decoded once into a cache bounded by max_memory and
// dropped when the strips have passed them; the tiles a batch of strips needs are decoded side by
// side (threads) before the strips are drawn, within 3/4 of max_memory; GDAL's own block cache is
// capped at 64 MB.
// Size limits, checked from headers before anything is decoded or allocated: a tile whose decoded
// pixels (bands x sample bytes per px, +1 with a mask band) exceed max_memory is refused (it could never fit the
// cache: a decompression bomb -- a small PNG whose header claims 60000 x 60000 -- or a tile that
// needs a larger --max-memory); --skip-bad leaves it out of the grid. An output grid of more than
// max_pixels px (default 4e9: 4 gigapixels, ~16 GB of 8-bit RGB + mask) is refused (typically tiles
// that are not where they are thought to be, or a --dst-crs far from their own). Peak memory:
// max_memory + one decoded tile per thread + the strips in flight (<= ~128 MB) + GDAL's 64 MB.

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "cvml/common/enum_names.hpp"
#include "cvml/geo/affine.hpp"
#include "cvml/geo/raster.hpp"

namespace cvml::geo {

// Where tiles overlap: the last tile in name order wins (gdalbuildvrt's rule), the first wins, or
// the tiles are feathered (weights falling linearly to 0 at each tile's edge: no seams).
enum class BlendMode { kLast, kFirst, kFeather };
inline constexpr EnumNames<BlendMode, 3> kBlendModeNames{
    {{"last", BlendMode::kLast}, {"first", BlendMode::kFirst}, {"feather", BlendMode::kFeather}}};

struct StitchOptions {
  std::filesystem::path input;  // folder of tiles
  bool recursive = false;
  std::filesystem::path output;  // .tif
  bool overwrite = false;
  std::string pattern;          // "", "utm-en", "static", "xyz" or a {field} template
  std::string src_crs;          // CRS of names / world files without .prj
  double resolution = 0.0;      // utm-en with a north-up image in src_crs: pixel size, CRS units
  int zoom = -1;                // static / utm-en Web Mercator images: zoom level
  int scale = 1;                // Static-Maps scale (1 or 2)
  std::filesystem::path index;  // sidecar CSV
  int crop_top = 0, crop_bottom = 0, crop_left = 0, crop_right = 0;  // px removed from each tile
  std::optional<std::array<double, 4>> bbox;                         // xmin, ymin, xmax, ymax in the output CRS
  std::string dst_crs;                                               // output CRS ("" = the tiles' common one)
  std::optional<std::array<double, 2>> tr;                           // output pixel size x, y (> 0, output CRS units)
  std::string resample;          // "" = none needed (reprojection defaults to bilinear)
  double warp_error_px = 0.125;  // approximation of the reprojection, px (gdalwarp's -et; 0 = exact)
  bool register_tiles = false;
  double prior_px = 10.0;  // registration prior: std. dev. of a tile's offset, px
  BlendMode blend = BlendMode::kFeather;
  GeoTiffOptions tiff;
  bool overviews = false;
  bool cog = false;
  std::size_t max_memory = std::size_t{256} << 20;  // decoded-tile cache, bytes (also a tile's limit)
  double max_pixels = 4e9;                          // output grid limit, px (width x height)
  int threads = 1;
  bool skip_bad = false;
  std::filesystem::path gcp;         // control points CSV (see above)
  std::string gcp_crs;               // CRS of their world coordinates ("" = the tiles')
  std::vector<double> src_nodata;    // replaces the tiles' own nodata: one value for all bands or one per band
  std::optional<double> dst_nodata;  // the mosaic's nodata (default: the tiles')
  std::string output_type;           // --ot: the mosaic's data type ("" = the tiles'; GDAL's names)
  void check() const;                // throws cvml::Error("stitch", ...)
};

struct StitchTile {
  std::filesystem::path path;
  std::string name;                // relative to the input folder
  int width = 0, height = 0;       // after cropping
  int crop_x = 0, crop_y = 0;      // first file column/row kept
  GeoTransform gt;                 // world_from_pixel of the cropped tile, in crs
  std::shared_ptr<const Crs> crs;  // tiles in one CRS share the object
  std::string source;              // "embedded", "index", "pattern:<name>"
  Vec2 correction;                 // registration, output px
  // Data type, bands (nodata after --src-nodata; a nodata value no sample of the type can hold is
  // dropped with a warning), palette, alpha band; mask_band: a per-dataset mask band that is not
  // the alpha band or nodata (e.g. a cvml-stitch mosaic's).
  RasterFormat format;
  bool mask_band = false;
};

// Discovery + georeference (no pixels decoded beyond headers). Errors name the tile.
std::vector<StitchTile> discoverTiles(const StitchOptions& options, std::vector<std::string>* skipped);

// Pairwise phase correlation + global robust least squares. Returns per-tile corrections (output
// px, to add to the nominal position; every tile in the first tile's CRS at its pixel size) and fills `report`
// (optional) with pair and solve statistics. chain = true uses only consecutive tiles of a serpentine order, as the
// seed did (for comparison).
std::vector<Vec2> registerTiles(const std::vector<StitchTile>& tiles, double prior_px, int threads,
                                nlohmann::json* report, bool chain = false);

// The whole job: writes the mosaic and <output>.json; returns the report.
nlohmann::json stitch(const StitchOptions& options);

}  // namespace cvml::geo
