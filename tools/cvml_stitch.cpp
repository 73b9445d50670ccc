// cvml-stitch: raw satellite tiles -> one continuous, georeferenced, seamless GeoTIFF.
#include <algorithm>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/geo/stitch.hpp"
#include "cvml/tools/cli.hpp"

using namespace cvml;

int main(int argc, char** argv) {
  CLI::App app{
      "Stitches raw satellite tiles into one tiled, compressed, georeferenced GeoTIFF (+ a JSON report\n"
      "beside it). Georeference per tile: embedded GeoTIFF / world file, --index CSV, or a name --pattern.\n\n"
      "Examples:\n"
      "  cvml-stitch tiles/ -o mosaic.tif                                   # GeoTIFF or world-file tiles\n"
      "  cvml-stitch tiles/ --pattern utm-en --src-crs EPSG:32630 --zoom 20 --register -o oxford.tif\n"
      "  cvml-stitch tiles/ --pattern static --zoom 20 --crop-bottom 22 -o m.tif\n"
      "  cvml-stitch tiles/ --pattern xyz --blend last --compress zstd --cog -o m.tif\n"
      "  cvml-stitch tiles/ --index truth.csv -o m.tif\n"
      "  cvml-stitch utm_tiles/ --dst-crs EPSG:3857 --tr 0.15 --resample cubic -o m.tif  # reprojected (GDAL warper)\n",
      "cvml-stitch"};
  tools::CommonOptions common;
  tools::addCommonOptions(app, common, tools::kWithThreads | tools::kWithOverwrite);
  geo::StitchOptions o;
  std::string compress = "deflate";
  std::vector<double> bbox, tr;
  double max_memory_mb = 256;
  app.add_option("input", o.input, "Folder of tiles (.png .jpg .tif)")->required();
  app.add_option("-o,--output", o.output, "Output GeoTIFF")->required();
  app.add_flag("--recursive", o.recursive, "Also look in sub-folders");
  app.add_option(
      "--pattern", o.pattern,
      "Georeference from names: utm-en ({e}_{n}.{*}), static (satellite_{lat}_{lon}.{*}), xyz ({z}/{x}/{y}.{*}), "
      "or a template with {e} {n} | {x0} {y0} | {lat} {lon} | [{z}] {x} {y}, and {*}");
  app.add_option("--src-crs", o.src_crs, "CRS of utm-en names and of world files without .prj (e.g. EPSG:32630)");
  app.add_option("--resolution", o.resolution, "utm-en: tiles are north-up in --src-crs with this pixel size");
  app.add_option("--zoom", o.zoom, "static / utm-en: Web Mercator zoom of the images");
  app.add_option("--scale", o.scale, "Static-Maps scale (1 or 2)")->capture_default_str();
  app.add_option("--index", o.index,
                 "Sidecar CSV: file + crs,gt0..gt5 (cvml-synth's truth.csv) | crs,cx,cy,resolution | "
                 "crs,x0,y0,resolution | lat,lon,zoom[,scale]; crs 'local': relative positions only, see --gcp");
  app.add_option("--crop-top", o.crop_top, "Rows removed at the top of each tile");
  app.add_option("--crop-bottom", o.crop_bottom, "Rows removed at the bottom (a provider's logo strip)");
  app.add_option("--crop-left", o.crop_left, "Columns removed at the left");
  app.add_option("--crop-right", o.crop_right, "Columns removed at the right");
  app.add_option("--bbox", bbox, "xmin ymin xmax ymax in the output CRS (with --tr: exactly gdalwarp's -te grid)")
      ->expected(4);
  app.add_option("--dst-crs", o.dst_crs, "Output CRS (default: the tiles' common CRS); other tiles are reprojected");
  app.add_option("--tr", tr, "Output pixel size: XRES [YRES] in output CRS units (default: the tiles' own)")
      ->expected(1, 2);
  app.add_option(
      "--resample", o.resample,
      "Resampling for reprojected/resized tiles: near, bilinear (default), cubic, cubicspline, lanczos, average, ...");
  app.add_option("--warp-error", o.warp_error_px, "Reprojection approximation error, px (gdalwarp's -et; 0 = exact)")
      ->capture_default_str();
  app.add_flag("--register", o.register_tiles,
               "Refine tile positions by phase correlation of every pair overlapping >= 64 x 64 px + robust global "
               "least squares (anchored to the tiles that agree with their georeference)");
  app.add_option("--prior", o.prior_px, "Registration prior: expected tile offset, px")->capture_default_str();
  tools::addEnumOption(app, "--blend", o.blend, geo::kBlendModeNames,
                       "last (as gdalbuildvrt), first, feather (seamless)");
  app.add_option("--ot", o.output_type,
                 "Output data type (Byte, UInt16, Int16, UInt32, Int32, UInt64, Int64, Float32, "
                 "Float64; default: the tiles'): converted as gdal_translate -ot (rounded, clamped)");
  app.add_option("--src-nodata", o.src_nodata,
                 "Nodata of the tiles: one value for all bands or one per band (replaces the files' own)")
      ->expected(1, 65535);
  double dst_nodata = 0;
  auto* dst_nodata_opt = app.add_option("--dst-nodata", dst_nodata,
                                        "Nodata of the mosaic (default: the tiles'; without any, an internal mask)");
  app.add_option("--compress", compress, "deflate, zstd, lzw, jpeg, webp, none")
      ->check(CLI::IsMember({"deflate", "zstd", "lzw", "jpeg", "webp", "none"}))
      ->capture_default_str();
  app.add_option("--deflate-level", o.tiff.deflate_level,
                 "DEFLATE effort 1..12 (libdeflate levels; 6 = zlib 6's ratio; GDAL's ZLEVEL=6 runs 7)")
      ->check(CLI::Range(1, 12))
      ->capture_default_str();
  app.add_option("--co", o.tiff.creation_options,
                 "GDAL creation option KEY=VALUE (repeatable; any but BIGTIFF= hands DEFLATE back to GDAL)");
  app.add_flag("--overviews", o.overviews, "Build internal overviews");
  app.add_flag("--cog", o.cog, "Write a Cloud Optimized GeoTIFF");
  app.add_option("--max-memory", max_memory_mb, "Decoded-tile cache, MB; a tile that decodes to more is refused")
      ->capture_default_str();
  app.add_option("--max-pixels", o.max_pixels, "Largest output grid accepted, px (width x height)")
      ->capture_default_str();
  app.add_option("--gcp", o.gcp,
                 "Control points CSV (col,row,x,y[,tile][,name]): an affine fit georeferences the mosaic");
  app.add_option("--gcp-crs", o.gcp_crs, "CRS of the control points' x,y (default: the tiles')");
  app.add_flag("--skip-bad", o.skip_bad, "Skip unreadable tiles (listed in the report) instead of failing");
  return tools::runTool(app, argc, argv, common, [&] {
    std::transform(compress.begin(), compress.end(), compress.begin(), ::toupper);
    o.tiff.compress = compress;
    if (*dst_nodata_opt) o.dst_nodata = dst_nodata;
    if (!tr.empty()) o.tr = std::array<double, 2>{tr[0], tr.size() > 1 ? tr[1] : tr[0]};
    if (!bbox.empty()) o.bbox = std::array<double, 4>{bbox[0], bbox[1], bbox[2], bbox[3]};
    if (!(max_memory_mb >= 1 && max_memory_mb <= 1e9)) throw Error("stitch", "--max-memory must be in [1, 1e9] MB");
    o.max_memory = static_cast<std::size_t>(max_memory_mb * 1024 * 1024);
    o.threads = static_cast<int>(common.threadCount());
    o.overwrite = common.overwrite;
    const auto r = geo::stitch(o);
    log::info("stitch: wrote {} ({} x {} px, coverage {:.1f}%)", o.output.string(), r["grid"]["width"].get<int>(),
              r["grid"]["height"].get<int>(), 100.0 * r["coverage"].get<double>());
  });
}
