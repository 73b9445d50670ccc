// cvml-stitch on real rasters of every kind: data types, band counts, nodata, alpha, palettes --
// against GDAL (gdalbuildvrt + gdal_translate for mosaics, gdalwarp for reprojection).
//
// Sources: Debian's r-cran-terra (elev.tif: Int16 DEM with nodata -32768, WGS 84; test.grd:
// Float32 grid with nodata -3.4e38; logo.tif: 3-band Byte image), fetched by the tests
// (test::debianFile). The RGBA, RGBN, palette and UInt16 rasters are made from them here (alpha =
// the logo's non-white pixels; N = 255 - red; a 64-colour palette of the logo's quantised colours;
// the DEM + 1000 as UInt16 with nodata 0).
#include <gdal_priv.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <optional>

#include "cvml/geo/gdal_support.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using cvml::test::runCommand;

namespace {

// A raster as GDAL reads it: everything the comparison looks at.
struct Raster {
  int w = 0, h = 0;
  GDALDataType type = GDT_Unknown;
  std::vector<std::optional<double>> nodata;
  std::vector<GDALColorInterp> colour;
  std::vector<std::string> description;
  std::vector<std::array<short, 4>> palette;
  std::vector<double> px;  // band-sequential
  std::array<double, 6> gt{};
  bool mask_band = false;
  std::vector<std::uint8_t> valid;  // band 1's mask as GDAL derives it (mask band, alpha or nodata): > 0 = valid
  int bands() const { return static_cast<int>(nodata.size()); }
  double at(int b, std::size_t k) const { return px[static_cast<std::size_t>(b) * w * h + k]; }
};

Raster readRaster(const fs::path& p) {
  cvml::geo::initGdal();
  GDALDatasetUniquePtr ds(GDALDataset::Open(p.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY));
  REQUIRE(ds);
  Raster r;
  r.w = ds->GetRasterXSize();
  r.h = ds->GetRasterYSize();
  r.type = ds->GetRasterBand(1)->GetRasterDataType();
  ds->GetGeoTransform(r.gt.data());
  const int nb = ds->GetRasterCount();
  r.px.resize(static_cast<std::size_t>(nb) * r.w * r.h);
  for (int b = 1; b <= nb; ++b) {
    GDALRasterBand* band = ds->GetRasterBand(b);
    int has = 0;
    const double nd = band->GetNoDataValue(&has);
    r.nodata.push_back(has ? std::optional<double>(nd) : std::nullopt);
    r.colour.push_back(band->GetColorInterpretation());
    r.description.push_back(band->GetDescription());
    REQUIRE(band->RasterIO(GF_Read, 0, 0, r.w, r.h, r.px.data() + static_cast<std::size_t>(b - 1) * r.w * r.h, r.w, r.h,
                           GDT_Float64, 0, 0, nullptr) == CE_None);
  }
  r.valid.resize(static_cast<std::size_t>(r.w) * r.h);
  REQUIRE(ds->GetRasterBand(1)->GetMaskBand()->RasterIO(GF_Read, 0, 0, r.w, r.h, r.valid.data(), r.w, r.h, GDT_Byte, 0,
                                                        0, nullptr) == CE_None);
  const int flags = ds->GetRasterBand(1)->GetMaskFlags();
  r.mask_band = (flags & GMF_PER_DATASET) && !(flags & (GMF_ALL_VALID | GMF_NODATA | GMF_ALPHA));
  if (const GDALColorTable* ct = ds->GetRasterBand(1)->GetColorTable())
    for (int i = 0; i < ct->GetColorEntryCount(); ++i) {
      const GDALColorEntry* e = ct->GetColorEntry(i);
      r.palette.push_back({e->c1, e->c2, e->c3, e->c4});
    }
  return r;
}

bool sameValue(double a, double b) {
  return a == b || (std::isnan(a) && std::isnan(b));
}
// Nodata of a band of `type`: a Float32 band's nodata is a float (GDAL's VRT prints it with fewer
// digits than a double needs, so the double read back differs beyond float precision).
bool sameNodata(double a, double b, GDALDataType type) {
  return type == GDT_Float32 ? sameValue(static_cast<float>(a), static_cast<float>(b)) : sameValue(a, b);
}

// "" when `ours` is GDAL's `ref` in type, bands, nodata (not on an alpha band: gdalbuildvrt gives
// the alpha band of RGBA sources nodata 255 for its compositing), colour interpretation, palette
// and every sample; else the first difference.
std::string differ(const Raster& ours, const Raster& ref) {
  if (ours.w != ref.w || ours.h != ref.h)
    return "size " + std::to_string(ours.w) + "x" + std::to_string(ours.h) + " vs " + std::to_string(ref.w) + "x" +
           std::to_string(ref.h);
  if (ours.type != ref.type)
    return std::string("type ") + GDALGetDataTypeName(ours.type) + " vs " + GDALGetDataTypeName(ref.type);
  if (ours.bands() != ref.bands())
    return "bands " + std::to_string(ours.bands()) + " vs " + std::to_string(ref.bands());
  for (int b = 0; b < ref.bands(); ++b) {
    if (ours.colour[b] != ref.colour[b])
      return "band " + std::to_string(b + 1) + " colour " + GDALGetColorInterpretationName(ours.colour[b]) + " vs " +
             GDALGetColorInterpretationName(ref.colour[b]);
    if (ref.colour[b] != GCI_AlphaBand && (ours.nodata[b].has_value() != ref.nodata[b].has_value() ||
                                           (ref.nodata[b] && !sameNodata(*ours.nodata[b], *ref.nodata[b], ref.type))))
      return "band " + std::to_string(b + 1) + " nodata " +
             (ours.nodata[b] ? std::to_string(*ours.nodata[b]) : "none") + " vs " +
             (ref.nodata[b] ? std::to_string(*ref.nodata[b]) : "none");
  }
  if (ours.palette != ref.palette)
    return "palette of " + std::to_string(ours.palette.size()) + " vs " + std::to_string(ref.palette.size()) +
           " entries";
  for (int i = 0; i < 6; ++i)
    if (std::abs(ours.gt[i] - ref.gt[i]) > 1e-9 * std::max(1.0, std::abs(ref.gt[i])))
      return "geotransform term " + std::to_string(i);
  std::size_t n = 0, first = 0;
  for (std::size_t i = 0; i < ref.px.size(); ++i)
    if (!sameValue(ours.px[i], ref.px[i]) && n++ == 0) first = i;
  if (n) {
    const std::size_t plane = static_cast<std::size_t>(ref.w) * ref.h;
    return std::to_string(n) + " samples differ, first band " + std::to_string(first / plane + 1) + " pixel " +
           std::to_string(first % plane) + ": " + std::to_string(ours.px[first]) + " vs " +
           std::to_string(ref.px[first]);
  }
  return "";
}

// Writes a GeoTIFF (or, with png = true, a PNG + world file, no .aux.xml) of `type` from
// band-sequential samples.
void writeRaster(const fs::path& p, int w, int h, GDALDataType type, const std::vector<std::vector<double>>& bands,
                 const std::array<double, 6>& gt, const std::string& srs, std::optional<double> nodata = {},
                 const std::vector<GDALColorInterp>& colour = {}, const GDALColorTable* palette = nullptr,
                 const std::vector<std::string>& descriptions = {}) {
  cvml::geo::initGdal();
  GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
  const int alpha = !colour.empty() && colour.back() == GCI_AlphaBand;
  char** co = nullptr;
  if (alpha) co = CSLSetNameValue(co, "ALPHA", "YES");
  if (bands.size() >= 3 && type == GDT_Byte) co = CSLSetNameValue(co, "PHOTOMETRIC", "RGB");
  GDALDatasetUniquePtr ds(drv->Create(p.c_str(), w, h, static_cast<int>(bands.size()), type, co));
  CSLDestroy(co);
  REQUIRE(ds);
  ds->SetGeoTransform(const_cast<double*>(gt.data()));
  OGRSpatialReference sr;
  sr.SetFromUserInput(srs.c_str());
  ds->SetSpatialRef(&sr);
  for (std::size_t b = 0; b < bands.size(); ++b) {
    GDALRasterBand* band = ds->GetRasterBand(static_cast<int>(b) + 1);
    if (nodata && !(alpha && b + 1 == bands.size())) band->SetNoDataValue(*nodata);
    if (b < colour.size()) band->SetColorInterpretation(colour[b]);
    if (b < descriptions.size()) band->SetDescription(descriptions[b].c_str());
    if (palette && b == 0) band->SetColorTable(const_cast<GDALColorTable*>(palette));
    REQUIRE(band->RasterIO(GF_Write, 0, 0, w, h, const_cast<double*>(bands[b].data()), w, h, GDT_Float64, 0, 0,
                           nullptr) == CE_None);
  }
}

struct Source {
  std::string name;
  fs::path file;
  bool png_too;     // also cut into PNG + world-file tiles
  std::string crs;  // for the PNG tiles (world file + .prj)
};

// The test rasters, made in the current folder from terra's files.
std::vector<Source> sources() {
  const fs::path elev = cvml::test::debianFile("r-cran-terra", "terra/ex/elev.tif");
  const fs::path grd = cvml::test::debianFile("r-cran-terra", "terra/ex/test.grd");
  const fs::path logo = cvml::test::debianFile("r-cran-terra", "terra/ex/logo.tif");
  std::vector<Source> out;
  REQUIRE(runCommand("gdal_translate -q " + elev.string() + " int16_dem.tif").exit_code == 0);
  out.push_back({"int16_dem", "int16_dem.tif", false, ""});
  REQUIRE(runCommand("gdal_translate -q " + grd.string() + " float32_grid.tif").exit_code == 0);
  out.push_back({"float32_grid", "float32_grid.tif", false, ""});
  // The logo: 101 x 77, no CRS (placed in Web Mercator here), nodata -1 (no Byte can be -1: dropped).
  const Raster lg = readRaster(logo);
  const Raster dem = readRaster("int16_dem.tif");
  const std::array<double, 6> lgt{-8000, 30, 0, 6000, 0, -30};
  const std::string merc = "EPSG:3857";
  std::vector<std::vector<double>> rgb(3);
  for (int b = 0; b < 3; ++b)
    rgb[b].assign(lg.px.begin() + static_cast<long>(b) * lg.w * lg.h,
                  lg.px.begin() + static_cast<long>(b + 1) * lg.w * lg.h);
  writeRaster("byte_grey.tif", lg.w, lg.h, GDT_Byte, {rgb[0]}, lgt, merc);
  out.push_back({"byte_grey", "byte_grey.tif", true, merc});
  std::vector<double> alpha(rgb[0].size()), nir(rgb[0].size()), index(rgb[0].size());
  GDALColorTable table;
  for (int i = 0; i < 64; ++i) {
    const GDALColorEntry e{static_cast<short>(32 + 64 * (i / 16)), static_cast<short>(32 + 64 * (i / 4 % 4)),
                           static_cast<short>(32 + 64 * (i % 4)), 255};
    table.SetColorEntry(i, &e);
  }
  for (std::size_t k = 0; k < alpha.size(); ++k) {
    alpha[k] = std::min({rgb[0][k], rgb[1][k], rgb[2][k]}) > 240 ? 0 : 255;
    nir[k] = 255 - rgb[0][k];
    index[k] = std::floor(rgb[0][k] / 64) * 16 + std::floor(rgb[1][k] / 64) * 4 + std::floor(rgb[2][k] / 64);
  }
  writeRaster("rgba.tif", lg.w, lg.h, GDT_Byte, {rgb[0], rgb[1], rgb[2], alpha}, lgt, merc, {},
              {GCI_RedBand, GCI_GreenBand, GCI_BlueBand, GCI_AlphaBand});
  out.push_back({"rgba", "rgba.tif", true, merc});
  writeRaster("rgbn.tif", lg.w, lg.h, GDT_Byte, {rgb[0], rgb[1], rgb[2], nir}, lgt, merc, {},
              {GCI_RedBand, GCI_GreenBand, GCI_BlueBand, GCI_Undefined}, nullptr, {"red", "green", "blue", "nir"});
  out.push_back({"rgbn", "rgbn.tif", false, merc});
  writeRaster("palette.tif", lg.w, lg.h, GDT_Byte, {index}, lgt, merc, {}, {GCI_PaletteIndex}, &table);
  out.push_back({"palette", "palette.tif", true, merc});
  std::vector<double> dem16(dem.px.size());
  for (std::size_t k = 0; k < dem16.size(); ++k) dem16[k] = dem.px[k] == -32768 ? 0 : dem.px[k] + 1000;
  writeRaster("uint16_dem.tif", dem.w, dem.h, GDT_UInt16, {dem16}, dem.gt, "EPSG:4326", 0.0);
  out.push_back({"uint16_dem", "uint16_dem.tif", true, "EPSG:4326"});
  return out;
}

// Cuts `src` into a 3 x 3 grid of tiles overlapping by `overlap` px (gdal_translate -srcwin keeps
// type, nodata, colours, palette, alpha): GeoTIFF, or PNG + .wld + .prj (no .aux.xml: the seed's
// format). Returns the tile paths in cvml-stitch's order (sorted names).
std::vector<std::string> cutGrid(const Source& s, const fs::path& dir, bool png, int overlap) {
  fs::create_directories(dir);
  const Raster r = readRaster(s.file);
  std::vector<std::string> names;
  const int n = 3;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const int x0 = std::max(0, j * r.w / n - overlap / 2), y0 = std::max(0, i * r.h / n - overlap / 2);
      const int x1 = std::min(r.w, (j + 1) * r.w / n + overlap / 2),
                y1 = std::min(r.h, (i + 1) * r.h / n + overlap / 2);
      const fs::path t = dir / ("t" + std::to_string(i) + std::to_string(j) + (png ? ".png" : ".tif"));
      REQUIRE(runCommand("gdal_translate -q " + std::string(png ? "-of PNG -co WORLDFILE=YES " : "") + "-srcwin " +
                         std::to_string(x0) + " " + std::to_string(y0) + " " + std::to_string(x1 - x0) + " " +
                         std::to_string(y1 - y0) + " " + s.file.string() + " " + t.string())
                  .exit_code == 0);
      if (png) {
        fs::remove(t.string() + ".aux.xml");
        fs::path prj = t;
        prj.replace_extension(".prj");
        REQUIRE(runCommand("gdalsrsinfo -o wkt1 " + s.crs + " > " + prj.string()).exit_code == 0);
      }
      names.push_back(t.string());
    }
  return names;
}

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += " " + x;
  return s;
}

std::string stitchTool() {
  return (cvml::test::toolsDir() / "cvml-stitch").string();
}

const Source& named(const std::vector<Source>& all, const std::string& name) {
  for (const Source& s : all)
    if (s.name == name) return s;
  FAIL("no source " << name);
  throw;
}

}  // namespace

TEST_CASE("mosaics of real rasters of every kind are gdalbuildvrt's: type, bands, nodata, palette, values",
          "[stitch][formats][real]") {
  for (const Source& s : sources())
    for (const bool png : {false, true}) {
      if (png && !s.png_too) continue;
      INFO(s.name << (png ? " as PNG + world-file tiles" : " as GeoTIFF tiles"));
      const fs::path dir = s.name + (png ? "_png" : "_tif");
      const auto tiles = cutGrid(s, dir, png, 12);
      const std::string out = dir.string() + ".tif";
      const auto r = runCommand(stitchTool() + " " + dir.string() + " -o " + out + " --blend last --quiet");
      REQUIRE(r.exit_code == 0);
      REQUIRE(
          runCommand("gdalbuildvrt -q ref.vrt" + join(tiles) + " && gdal_translate -q ref.vrt ref_" + out).exit_code ==
          0);
      const Raster ours = readRaster(out), ref = readRaster("ref_" + out);
      CHECK(differ(ours, ref) == "");
      // Nothing is left unmarked: without nodata or alpha, holes live in the mask band.
      CHECK(ours.mask_band == (!ref.nodata[0] && ref.colour.back() != GCI_AlphaBand));
      if (s.name == "rgbn" && !png) CHECK(ours.description == std::vector<std::string>{"red", "green", "blue", "nir"});
      if (s.name == "int16_dem") {
        // The DEM really has nodata and it stayed nodata (GDAL's 0.x builds turned it into 0).
        std::size_t nd = 0;
        for (double v : ours.px) nd += v == -32768;
        CHECK(nd > 1000);
      }
    }
}

TEST_CASE("nodata never blends: feathered tiles with nodata keep every nodata pixel and every value",
          "[stitch][formats][real]") {
  const auto all = sources();
  for (const Source& s : all) {
    if (s.name != "int16_dem" && s.name != "float32_grid") continue;
    INFO(s.name);
    cutGrid(s, s.name, false, 20);
    REQUIRE(runCommand(stitchTool() + " " + s.name + " -o f.tif --blend feather --overwrite --quiet").exit_code == 0);
    const Raster ours = readRaster("f.tif"), src = readRaster(s.file);
    // Tiles of one image: feathering averages equal values, so the mosaic is the image itself --
    // unless a nodata sample leaked into a weighted mean (it would drag valid pixels by ~1e4..1e38).
    REQUIRE(ours.w == src.w);
    REQUIRE(ours.h == src.h);
    // (terra's Float32 grid marks NA as NaN, not as its nodata -3.4e38: NaN is missing too, and
    // stays NaN.)
    std::size_t off = 0, nodata_kept = 0, nodata_src = 0;
    const auto missing = [](const Raster& r, std::size_t k) {
      return std::isnan(r.px[k]) || static_cast<float>(r.px[k]) == static_cast<float>(*r.nodata[0]);
    };
    for (std::size_t k = 0; k < src.px.size(); ++k) {
      const bool nd = missing(src, k);
      nodata_src += nd;
      if (nd)
        nodata_kept += missing(ours, k) && (std::isnan(src.px[k]) == std::isnan(ours.px[k]));
      else
        off += std::abs(ours.px[k] - src.px[k]) > (src.type == GDT_Float32 ? 1e-4 * std::abs(src.px[k]) : 0.5);
    }
    CHECK(nodata_src > 100);
    CHECK(nodata_kept == nodata_src);
    CHECK(off == 0);
  }
}

TEST_CASE("mixed data types and band counts are refused in one line, and --ot converts as gdal_translate -ot",
          "[stitch][formats][real]") {
  const auto all = sources();
  const Source& dem = named(all, "int16_dem");
  cutGrid(dem, "mixed", false, 12);
  REQUIRE(runCommand("gdal_translate -q -ot Float32 mixed/t11.tif f.tif && mv f.tif mixed/t11.tif").exit_code == 0);
  auto r = runCommand(stitchTool() + " mixed -o m.tif --quiet");
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("tile t11.tif: data type Float32 differs from Int16 of t00.tif (give --ot TYPE") !=
        std::string::npos);
  CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  CHECK(!fs::exists("m.tif"));
  // --ot Int16: the Float32 tile's samples come back (they are the DEM's integers).
  r = runCommand(stitchTool() + " mixed -o m.tif --ot Int16 --blend last --quiet");
  REQUIRE(r.exit_code == 0);
  const Raster ours = readRaster("m.tif"), src = readRaster(dem.file);
  CHECK(ours.type == GDT_Int16);
  CHECK(ours.px == src.px);
  // --ot Byte as gdal_translate -ot Byte: rounded, clamped (elevations 141..547 -> 141..255).
  REQUIRE(runCommand(stitchTool() + " mixed -o b.tif --ot Byte --blend last --quiet").exit_code == 0);
  REQUIRE(runCommand("gdal_translate -q -ot Byte " + dem.file.string() + " ref_b.tif").exit_code == 0);
  CHECK(differ(readRaster("b.tif"), readRaster("ref_b.tif")) == "");
  // A band more in one tile.
  cutGrid(named(all, "byte_grey"), "bands", false, 12);
  REQUIRE(runCommand("gdal_translate -q -b 1 -b 1 bands/t01.tif f.tif && mv f.tif bands/t01.tif").exit_code == 0);
  r = runCommand(stitchTool() + " bands -o m2.tif --quiet");
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("tile t01.tif: band count 2 differs from 1 of t00.tif") != std::string::npos);
  // A palette cannot be feathered.
  cutGrid(named(all, "palette"), "pal", false, 12);
  r = runCommand(stitchTool() + " pal -o p.tif --quiet");
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("has a palette: its indices cannot be feathered") != std::string::npos);
}

TEST_CASE("the tiles nodata is replaced by --src-nodata and the mosaic nodata set by --dst-nodata",
          "[stitch][formats][real]") {
  const auto all = sources();
  const Source& grey = named(all, "byte_grey");  // the logo's red band, no nodata; white (255) background
  cutGrid(grey, "g", false, 12);
  REQUIRE(runCommand(stitchTool() + " g -o n.tif --src-nodata 255 --dst-nodata 7 --blend last --quiet").exit_code == 0);
  REQUIRE(runCommand("gdalbuildvrt -q -srcnodata 255 -vrtnodata 7 ref.vrt g/*.tif && gdal_translate -q ref.vrt ref.tif")
              .exit_code == 0);
  const Raster ours = readRaster("n.tif");
  CHECK(differ(ours, readRaster("ref.tif")) == "");
  REQUIRE(ours.nodata[0]);
  CHECK(*ours.nodata[0] == 7);
  CHECK(std::count(ours.px.begin(), ours.px.end(), 7.0) > 100);
  CHECK(std::count(ours.px.begin(), ours.px.end(), 255.0) == 0);
}

namespace {
// Reprojection of `tiles` vs gdalwarp of the uncut `src` onto one grid: output pixels = f x
// gdalwarp's suggested size, -et 0 / --warp-error 0 (exact transformer both sides). Returns the
// share of pixels valid in both that are within 1 DN, and counts the pixels valid in one only.
struct WarpDiff {
  double within1 = 0, mean_abs = 0;
  std::size_t footprint_diff = 0, valid = 0;
  int max_diff = 0;
};
WarpDiff compareWarp(const fs::path& src, const fs::path& tiles, const std::string& dst, double f,
                     const std::string& method, bool dst_alpha) {
  REQUIRE(runCommand("gdalwarp -q -overwrite -t_srs " + dst + " " + src.string() + " suggested.tif").exit_code == 0);
  const Raster sug = readRaster("suggested.tif");
  const double res = sug.gt[1] * f;
  char te[256];
  std::snprintf(te, sizeof te, "%.10f %.10f %.10f %.10f", sug.gt[0], sug.gt[3] + sug.gt[5] * sug.h,
                sug.gt[0] + sug.gt[1] * sug.w, sug.gt[3]);
  const std::string tr = std::to_string(res) + " " + std::to_string(res);
  REQUIRE(runCommand("gdalwarp -q -overwrite -t_srs " + dst + " -te " + te + " -tr " + tr + " -r " + method +
                     " -et 0 " + (dst_alpha ? "-dstalpha " : "") + src.string() + " ref_warp.tif")
              .exit_code == 0);
  const auto r = runCommand(stitchTool() + " " + tiles.string() + " -o warp.tif --overwrite --quiet --dst-crs " + dst +
                            " --bbox " + te + " --tr " + tr + " --resample " + method + " --warp-error 0");
  REQUIRE(r.exit_code == 0);
  const Raster ours = readRaster("warp.tif"), ref = readRaster("ref_warp.tif");
  REQUIRE(ours.w == ref.w);
  REQUIRE(ours.h == ref.h);
  WarpDiff d;
  std::size_t ok = 0;
  // Floating point: NaN is missing too; "within 1 DN" becomes within 1e-4 relative.
  const bool floating = GDALDataTypeIsFloating(ref.type);
  for (std::size_t k = 0; k < ref.valid.size(); ++k) {
    const bool a = ours.valid[k] > 0 && !std::isnan(ours.at(0, k)), b = ref.valid[k] > 0 && !std::isnan(ref.at(0, k));
    d.footprint_diff += a != b;
    if (!(a && b)) continue;
    ++d.valid;
    const double e = std::abs(ours.at(0, k) - ref.at(0, k));
    ok += floating ? e <= 1e-4 * std::max(std::abs(ref.at(0, k)), 1e-6) : e <= 1.0;
    d.mean_abs += e;
    d.max_diff = std::max(d.max_diff, static_cast<int>(std::lround(e)));
  }
  d.within1 = d.valid ? static_cast<double>(ok) / d.valid : 0;
  d.mean_abs = d.valid ? d.mean_abs / d.valid : 0;
  return d;
}
}  // namespace

TEST_CASE("tiles with and without nodata reproject as gdalwarp of the uncut image, at every scale and resampling",
          "[stitch][formats][warp][real]") {
  // terra's DEM (Int16, nodata -32768, WGS 84) at 50.2 N into Web Mercator: gdalwarp's suggested
  // pixel is 1196 m, the source's 927 x 1442 m there. Output pixel = f x 1196 m: f = 0.78 keeps the
  // x scale (1.0x), f = 1 down-samples x by 1.29 (the scale where GDAL-per-tile drifted by up to
  // 23 DN), f = 3 by 3.9; f = 0.5 and 0.25 up-sample y by 2.4 and 4.8.
  const auto all = sources();
  const Source& dem = named(all, "int16_dem");
  const Raster d = readRaster(dem.file);
  // terra's Float32 grid (nodata -3.4e38, NA stored as NaN) too, within 1e-4 relative.
  // The same DEM as 8-bit: with nodata 0 (the case: nodata bled up to 125 DN at its edges)
  // and with the 0s as data (no nodata: holes in the mask; gdalwarp -dstalpha).
  std::vector<double> bytes(d.px.size());
  for (std::size_t k = 0; k < bytes.size(); ++k)
    bytes[k] = d.px[k] == -32768 ? 0 : std::clamp(std::round((d.px[k] - 100) / 2), 1.0, 255.0);
  writeRaster("byte_nodata.tif", d.w, d.h, GDT_Byte, {bytes}, d.gt, "EPSG:4326", 0.0);
  writeRaster("byte_data.tif", d.w, d.h, GDT_Byte, {bytes}, d.gt, "EPSG:4326");
  const std::vector<std::pair<Source, bool>> cases = {{dem, false},
                                                      {named(all, "float32_grid"), false},
                                                      {{"byte_nodata", "byte_nodata.tif", false, ""}, false},
                                                      {{"byte_data", "byte_data.tif", false, ""}, true}};
  for (const auto& [s, alpha] : cases) {
    cutGrid(s, s.name + "_tiles", false, 30);
    for (const double f : {0.78, 1.0, 2.0, 3.0, 0.5, 0.25})
      for (const std::string method : {"near", "bilinear", "cubic", "average"}) {
        INFO(s.name << " f = " << f << " " << method);
        const WarpDiff w = compareWarp(s.file, s.name + "_tiles", "EPSG:3857", f, method, alpha);
        CHECK(w.valid > 100);
        CHECK(w.footprint_diff == 0);
        CHECK(w.within1 >= 0.999);
        if (method == "near") CHECK(w.max_diff == 0);
      }
  }
  // gdalwarp's other methods on the DEM, at 1.29x and 3.9x down-sampling and 4.8x up-sampling.
  for (const double f : {1.0, 3.0, 0.25})
    for (const std::string method : {"cubicspline", "lanczos", "mode", "max", "min", "med", "q1", "q3", "sum", "rms"}) {
      INFO("int16_dem f = " << f << " " << method);
      const WarpDiff w = compareWarp(dem.file, "int16_dem_tiles", "EPSG:3857", f, method, false);
      CHECK(w.valid > 400);
      CHECK(w.footprint_diff == 0);
      CHECK(w.within1 >= 0.999);
    }
}

TEST_CASE("a reprojected mosaic's default grid is gdalwarp's for the uncut image", "[stitch][formats][warp][real]") {
  // GDALSuggestedWarpOutput2 of the source grid as a whole, not the finest of the tiles' own
  // suggestions (which gave 584 x 672 px at 14.668 m where gdalwarp picks 581 x 670 at 14.7085 m).
  const auto all = sources();
  for (const std::string name : {"int16_dem", "float32_grid"}) {
    const Source& s = named(all, name);
    INFO(name);
    cutGrid(s, name + "_t", false, 16);
    REQUIRE(runCommand(stitchTool() + " " + name + "_t -o d.tif --overwrite --quiet --dst-crs EPSG:32631").exit_code ==
            0);
    REQUIRE(runCommand("gdalwarp -q -overwrite -t_srs EPSG:32631 " + s.file.string() + " gw.tif").exit_code == 0);
    const Raster ours = readRaster("d.tif"), ref = readRaster("gw.tif");
    CHECK(ours.w == ref.w);
    CHECK(ours.h == ref.h);
    for (int k = 0; k < 6; ++k) CHECK(ours.gt[k] == Approx(ref.gt[k]).epsilon(1e-9).margin(1e-9));
  }
}

TEST_CASE("tiles with a rotated geotransform reproject through the warper as gdalwarp does",
          "[stitch][formats][warp][real]") {
  // terra's DEM given a geotransform rotated by 12 degrees (as a scanned map or an aerial frame
  // carries it), cut into tiles (gdal_translate keeps the rotation), stitched into EPSG:3857.
  const auto all = sources();
  const Raster d = readRaster(named(all, "int16_dem").file);
  const double r = d.gt[1], th = 12 * M_PI / 180;
  const std::array<double, 6> rot{d.gt[0], r * std::cos(th), r * std::sin(th),
                                  d.gt[3], r * std::sin(th), -r * std::cos(th)};
  writeRaster("rotated.tif", d.w, d.h, GDT_Int16, {d.px}, rot, "EPSG:4326", -32768.0);
  const Source s{"rotated", "rotated.tif", false, ""};
  cutGrid(s, "rot_tiles", false, 30);
  {
    const Raster t = readRaster("rot_tiles/t11.tif");
    REQUIRE(t.gt[2] != 0);  // the tiles really are rotated
  }
  // The default grid is gdalwarp's, and the pixels are.
  REQUIRE(runCommand(stitchTool() + " rot_tiles -o rd.tif --quiet --dst-crs EPSG:3857").exit_code == 0);
  REQUIRE(runCommand("gdalwarp -q -overwrite -t_srs EPSG:3857 rotated.tif rgw.tif").exit_code == 0);
  const Raster ours = readRaster("rd.tif"), ref = readRaster("rgw.tif");
  CHECK(ours.w == ref.w);
  CHECK(ours.h == ref.h);
  for (int k = 0; k < 6; ++k) CHECK(ours.gt[k] == Approx(ref.gt[k]).epsilon(1e-9).margin(1e-9));
  // near is exact. Bilinear and cubic widen with the kernel scale GDAL derives per warped window
  // (destination window over its source window); for a rotated source gdalwarp itself splits the
  // whole image into chunks of other ratios (here 95 x 71 px from 95 x 59), so there is no one
  // scale to match: the pixels agree to within the scale's effect.
  for (const std::string method : {"near", "bilinear", "cubic"}) {
    INFO(method);
    const WarpDiff w = compareWarp("rotated.tif", "rot_tiles", "EPSG:3857", 1.0, method, false);
    CHECK(w.valid > 2000);
    CHECK(w.footprint_diff == 0);
    if (method == "near") {
      CHECK(w.max_diff == 0);
    } else {
      CHECK(w.within1 >= 0.9);
      CHECK(w.mean_abs <= 0.5);
    }
  }
}

TEST_CASE("a warped tile's nodata never erases a copied tile's data where they overlap",
          "[stitch][formats][warp][real]") {
  // Tile a: the DEM's left part on the output grid (copied). Tile b: its right part, overlapping a
  // by 30 columns, reprojected to Web Mercator first (so it has nodata corners of its own) and
  // warped back. Feathered, a sample that a copies must stay data even where b's kernel says nodata.
  const auto all = sources();
  const Source& dem = named(all, "int16_dem");
  fs::create_directories("mix");
  REQUIRE(runCommand("gdal_translate -q -srcwin 0 0 60 90 " + dem.file.string() + " mix/a.tif").exit_code == 0);
  REQUIRE(runCommand("gdal_translate -q -srcwin 30 0 65 90 " + dem.file.string() +
                     " b4326.tif && gdalwarp -q -t_srs EPSG:3857 b4326.tif mix/b.tif")
              .exit_code == 0);
  REQUIRE(runCommand(stitchTool() + " mix -o mix.tif --quiet --dst-crs EPSG:4326").exit_code == 0);
  const Raster ours = readRaster("mix.tif"), a = readRaster("mix/a.tif");
  REQUIRE(ours.gt[0] == Approx(a.gt[0]));
  REQUIRE(ours.gt[3] == Approx(a.gt[3]));
  std::size_t lost = 0, data = 0;
  for (int y = 0; y < a.h; ++y)
    for (int x = 0; x < a.w; ++x) {
      if (a.at(0, static_cast<std::size_t>(y) * a.w + x) == -32768) continue;
      ++data;
      lost += ours.at(0, static_cast<std::size_t>(y) * ours.w + x) == -32768;
    }
  CHECK(data > 2000);
  CHECK(lost == 0);
}
