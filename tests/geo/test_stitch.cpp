// cvml-stitch: GDAL equivalence, registration, feathering, real imagery, bad input.
#include <gdal_priv.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <tuple>

#include "cvml/common/error.hpp"
#include "cvml/common/hash.hpp"
#include "cvml/common/prng.hpp"
#include "cvml/common/text.hpp"
#include "cvml/common/version.hpp"
#include "cvml/geo/raster.hpp"
#include "cvml/geo/stitch.hpp"
#include "cvml/geo/web_mercator.hpp"
#include "cvml/synth/dataset.hpp"
#include "cvml/synth/render.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml;
using namespace cvml::geo;
using cvml::test::runCommand;

namespace {
struct Image {
  int w = 0, h = 0;
  std::vector<std::uint8_t> rgb, mask;
  std::array<double, 6> gt{};
};
Image load(const fs::path& p) {
  const RasterReader r(p, "test");
  Image im;
  im.w = r.width();
  im.h = r.height();
  im.rgb.resize(static_cast<std::size_t>(im.w) * im.h * 3);
  im.mask.resize(static_cast<std::size_t>(im.w) * im.h);
  r.readWindow(0, 0, im.w, im.h, im.rgb.data(), im.mask.data());
  im.gt = r.geoTransform().toGdal();
  return im;
}

// Cuts `src` into an n x n grid of overlapping GeoTIFF tiles tile_<r>_<c>.tif; each tile's
// pixels get `brightness(k)` added (k = tile number), so that the blend order shows.
void cutTiles(const fs::path& src, const fs::path& dir, int n, int overlap, const std::function<int(int)>& brightness) {
  fs::create_directories(dir);
  const Image im = load(src);
  const RasterReader r(src, "test");
  const int tw = (im.w + (n - 1) * overlap) / n, th = (im.h + (n - 1) * overlap) / n;
  int k = 0;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j, ++k) {
      // The last row/column of tiles ends on the raster's edge.
      const int x0 = j == n - 1 ? im.w - tw : j * (tw - overlap), y0 = i == n - 1 ? im.h - th : i * (th - overlap);
      std::vector<std::uint8_t> buf(static_cast<std::size_t>(tw) * th * 3);
      for (int y = 0; y < th; ++y)
        for (int x = 0; x < tw * 3; ++x)
          buf[static_cast<std::size_t>(y) * tw * 3 + x] = static_cast<std::uint8_t>(
              std::clamp(im.rgb[(static_cast<std::size_t>(y0 + y) * im.w) * 3 + x0 * 3 + x] + brightness(k), 0, 255));
      const GeoTransform gt(Affine2::fromGdal(im.gt) * Affine2::translation(x0, y0));
      GeoTiffWriter wr(dir / ("tile_" + std::to_string(i) + "_" + std::to_string(j) + ".tif"), tw, th, 3, gt, r.crs(),
                       {}, false, "test");
      wr.writeRows(0, th, buf.data());
      wr.close();
    }
}

double seamEnergy(const Image& im, int n, int overlap) {
  // Squared horizontal/vertical gradients summed over the 4 px bands around the tile borders.
  const int tw = (im.w + (n - 1) * overlap) / n, th = (im.h + (n - 1) * overlap) / n;
  double e = 0;
  for (int j = 1; j < n; ++j)
    for (int seam : {j * (tw - overlap), j * (tw - overlap) + overlap - tw + tw}) {
      for (int y = 0; y < im.h; ++y)
        for (int x = seam - 2; x < seam + 2; ++x) {
          const std::size_t a = (static_cast<std::size_t>(y) * im.w + x) * 3;
          for (int c = 0; c < 3; ++c) e += std::pow(im.rgb[a + 3 + c] - im.rgb[a + c], 2);
        }
    }
  for (int i = 1; i < n; ++i) {
    const int seam = i * (th - overlap);
    for (int y = seam - 2; y < seam + 2; ++y)
      for (int x = 0; x < im.w; ++x) {
        const std::size_t a = (static_cast<std::size_t>(y) * im.w + x) * 3;
        for (int c = 0; c < 3; ++c) e += std::pow(im.rgb[a + 3 * im.w + c] - im.rgb[a + c], 2);
      }
  }
  return e;
}

// cvml-synth's utm-en tiles as the seed named them: <E>_<N>.png, Web Mercator zoom 20, UTM 30U.
StitchOptions utmEnTiles(const fs::path& input, const fs::path& output) {
  StitchOptions o;
  o.input = input;
  o.output = output;
  o.pattern = "utm-en";
  o.src_crs = "EPSG:32630";
  o.zoom = 20;
  return o;
}

fs::path worldSubset() {
  // A 1500 x 1300 piece of the synthetic world as a GeoTIFF (EPSG:3857).
  const fs::path src = test::synthSmall() / "world/satellite.tif";
  const auto r = runCommand("gdal_translate -q -srcwin 700 900 1500 1300 " + src.string() + " piece.tif");
  REQUIRE(r.exit_code == 0);
  return "piece.tif";
}
}  // namespace

TEST_CASE("blend last: identical to gdalbuildvrt + gdal_translate on the same tiles", "[stitch]") {
  const fs::path piece = worldSubset();
  cutTiles(piece, "tiles", 3, 120, [](int k) { return 8 * k - 30; });
  StitchOptions o;
  o.input = "tiles";
  o.output = "ours.tif";
  o.blend = BlendMode::kLast;
  o.threads = 2;
  stitch(o);
  // GDAL: the same files in the same (sorted) order; later sources win in a VRT.
  std::string files;
  std::vector<fs::path> sorted;
  for (auto& e : fs::directory_iterator("tiles")) sorted.push_back(e.path());
  std::sort(sorted.begin(), sorted.end());
  for (auto& p : sorted) files += " " + p.string();
  REQUIRE(runCommand("gdalbuildvrt -q gdal.vrt" + files).exit_code == 0);
  REQUIRE(runCommand("gdal_translate -q -co TILED=YES -co COMPRESS=DEFLATE gdal.vrt gdal.tif").exit_code == 0);
  const Image a = load("ours.tif"), b = load("gdal.tif");
  REQUIRE(a.w == b.w);
  REQUIRE(a.h == b.h);
  for (int k = 0; k < 6; ++k) CHECK(std::abs(a.gt[k] - b.gt[k]) <= 1e-9 * std::max(1.0, std::abs(b.gt[k])));
  CHECK(test::bytesDiffer(a.rgb, b.rgb) == "");
  // Every pixel is covered (alpha 255) and the pieces add up to the original's grid.
  CHECK(std::all_of(a.mask.begin(), a.mask.end(), [](std::uint8_t m) { return m == 255; }));
  const Image orig = load(piece);
  CHECK(orig.gt == a.gt);
  CHECK(RasterReader("ours.tif", "t").hasMask());
  const auto info = runCommand("gdalinfo ours.tif");
  CHECK(info.out.find("WGS 84 / Pseudo-Mercator") != std::string::npos);
  const auto report = nlohmann::json::parse(readFile("ours.tif.json", "t"));
  CHECK(report["coverage"] == 1.0);
  CHECK(report["grid"]["metres_per_pixel_at_centre"][0].get<double>() == Approx(0.0924).epsilon(0.01));
  // The common report layout (cvml/common/report.hpp): every tile with the hash of its file, the
  // mosaic with the hash of its bytes, the options that shaped it.
  CHECK(report["tool"] == "cvml-stitch");
  CHECK(report["version"] == cvml::kVersion);
  REQUIRE(report["inputs"].size() == 9);
  for (const auto& in : report["inputs"])
    CHECK(in["sha256"] == cvml::sha256HexOfFile(fs::path("tiles") / in["path"].get<std::string>(), "t"));
  REQUIRE(report["outputs"].size() == 1);
  CHECK(report["outputs"][0]["path"] == "ours.tif");
  CHECK(report["outputs"][0]["sha256"] == cvml::sha256HexOfFile("ours.tif", "t"));
  CHECK(report["outputs"][0]["bytes"] == fs::file_size("ours.tif"));
  CHECK(report["options"]["blend"] == "last");
  // Phase timings are reported in order (their values are not tested).
  CHECK(report["timings"]["discovery_and_grid"].get<double>() <= report["timings"]["mosaic_written"].get<double>());
  CHECK(report["timings"]["mosaic_written"].get<double>() <= report["timings"]["total"].get<double>());
}

TEST_CASE("tiles without brightness changes stitch back to the original exactly", "[stitch]") {
  const fs::path piece = worldSubset();
  cutTiles(piece, "tiles", 4, 64, [](int) { return 0; });
  for (const auto& [name, blend] : kBlendModeNames) {
    StitchOptions o;
    o.input = "tiles";
    o.output = std::string("m_") + name + ".tif";
    o.blend = blend;
    stitch(o);
    CHECK(test::bytesDiffer(load(o.output).rgb, load(piece).rgb) == "");
  }
}

TEST_CASE("feathering: seams carry no more gradient energy than last-wins", "[stitch]") {
  const fs::path piece = worldSubset();
  cutTiles(piece, "tiles", 3, 120, [](int k) { return (k % 2 ? 18 : -14) + 3 * k; });
  StitchOptions o;
  o.input = "tiles";
  o.blend = BlendMode::kLast;
  o.output = "last.tif";
  stitch(o);
  o.blend = BlendMode::kFeather;
  o.output = "feather.tif";
  stitch(o);
  const double e_last = seamEnergy(load("last.tif"), 3, 120), e_feather = seamEnergy(load("feather.tif"), 3, 120);
  INFO("seam energy last " << e_last << " feather " << e_feather);
  CHECK(e_feather <= e_last);
  CHECK(e_feather < 0.8 * e_last);
}

TEST_CASE("registration with one tile off moves that tile alone and leaves no hole", "[stitch][register]") {
  const fs::path piece = worldSubset();
  cutTiles(piece, "tiles", 3, 120, [](int) { return 0; });
  // tile_1_1 claims to lie 3 px right and 2 px below where its pixels belong.
  {
    GDALDatasetUniquePtr ds(GDALDataset::Open("tiles/tile_1_1.tif", GDAL_OF_RASTER | GDAL_OF_UPDATE));
    REQUIRE(ds);
    double gt[6];
    ds->GetGeoTransform(gt);
    gt[0] += 3 * gt[1];
    gt[3] += 2 * gt[5];
    ds->SetGeoTransform(gt);
  }
  StitchOptions o;
  o.input = "tiles";
  o.output = "reg.tif";
  o.register_tiles = true;
  o.threads = 2;
  const auto rep = stitch(o);
  for (const auto& c : rep["registration"]["corrections"]) {
    INFO(c.dump());
    const Vec2 d{c["dx_px"], c["dy_px"]};
    if (c["tile"] == "tile_1_1.tif") {
      CHECK(d.x == Approx(-3).margin(0.1));
      CHECK(d.y == Approx(-2).margin(0.1));
    } else {
      // The gauge sits on the tiles that agree: they stay where their georeference says.
      CHECK(std::abs(d.x) <= 0.05);
      CHECK(std::abs(d.y) <= 0.05);
    }
  }
  CHECK(rep["registration"]["unregistered_tiles"].empty());
  // No new holes: the grid is the original's and every pixel is covered; the content is back.
  const Image a = load("reg.tif"), orig = load(piece);
  REQUIRE(a.w == orig.w);
  REQUIRE(a.h == orig.h);
  CHECK(rep["coverage"] == 1.0);
  double err = 0;
  for (std::size_t i = 0; i < a.rgb.size(); ++i) err += std::abs(a.rgb[i] - orig.rgb[i]);
  CHECK(err / a.rgb.size() < 1.0);
}

TEST_CASE("registration says which tiles overlap too little to be registered", "[stitch][register]") {
  const fs::path piece = worldSubset();
  cutTiles(piece, "tiles", 3, 40, [](int) { return 0; });  // 40 px overlaps: under the 64 px pairs need
  const auto r = runCommand((test::toolsDir() / "cvml-stitch").string() + " tiles -o r.tif --register");
  REQUIRE(r.exit_code == 0);
  CHECK(r.err.find("--register: 9 of 9 tiles overlap no neighbour by >= 64 x 64 px") != std::string::npos);
  const auto rep = nlohmann::json::parse(readFile("r.tif.json", "t"));
  CHECK(rep["registration"]["unregistered_tiles"].size() == 9);
  CHECK(rep["registration"]["minimum_overlap_px"] == 64);
  CHECK(runCommand((test::toolsDir() / "cvml-stitch").string() + " --help").out.find(">= 64 x 64 px") !=
        std::string::npos);
}

TEST_CASE("registration recovers sigma = 3 px misregistration to < 0.5 px RMS", "[stitch]") {
  const auto synth = runCommand((test::toolsDir() / "cvml-synth").string() +
                                " -o mis --parts tiles --schemes utm-en --misregister 3 --quiet --threads 2");
  REQUIRE(synth.exit_code == 0);
  StitchOptions o = utmEnTiles("mis/tiles/utm-en", "reg.tif");
  o.register_tiles = true;
  o.threads = 2;
  const auto rep = stitch(o);
  std::map<std::string, Vec2> truth;
  const auto lines = readLines("mis/tiles/utm-en/truth.csv", "t");
  for (std::size_t i = 1; i < lines.size(); ++i) {
    const auto f = split(lines[i], ',');
    truth[std::string(f[0])] = {parseDouble(f[10], "t", "sx"), parseDouble(f[11], "t", "sy")};
  }
  const auto& corr = rep["registration"]["corrections"];
  REQUIRE(corr.size() == truth.size());
  // A common translation of all tiles is not observable from content: compare after removing it.
  Vec2 mean{0, 0};
  for (const auto& c : corr) mean = mean + (1.0 / corr.size()) * (Vec2{c["dx_px"], c["dy_px"]} - truth.at(c["tile"]));
  double sum2 = 0, sum2_none = 0;
  for (const auto& c : corr) {
    const Vec2 t = truth.at(c["tile"]);
    const Vec2 e = Vec2{c["dx_px"], c["dy_px"]} - t - mean;
    sum2 += e.x * e.x + e.y * e.y;
    sum2_none += t.x * t.x + t.y * t.y;
  }
  const double rms = std::sqrt(sum2 / (2 * corr.size()));
  INFO("RMS " << rms << " px (unregistered " << std::sqrt(sum2_none / (2 * corr.size())) << ")");
  CHECK(rms <= 0.5);
  CHECK(rep["registration"]["pairs_used"].get<int>() > 100);

  // The mosaic against the world rendered on its own grid. Mosaic pixel p shows tile pixel
  // p - (nominal + c) = world at p - mean (truth origin = nominal + shift): render there.
  synth::SynthOptions so;  // cvml-synth's defaults, as run above
  const synth::World world = synth::World::generate(synth::mainWorldOptions(so));
  const synth::SatelliteRenderer sat(world, synth::Appearance::forTime(so.satellite_time),
                                     synth::satelliteSampling(so));
  const auto psnr = [&](const fs::path& path, Vec2 offset) {
    const Image m = load(path);
    const Affine2 merc_from_px = Affine2::fromGdal(m.gt);
    const Vec2 w00 = globalPixelFromMercator(merc_from_px * Vec2{0, 0}, 20);
    const Vec2 w11 = globalPixelFromMercator(merc_from_px * Vec2{1, 1}, 20);
    const Affine2 wpx_from_px =
        Affine2(w11.x - w00.x, 0, w00.x, 0, w11.y - w00.y, w00.y) * Affine2::translation(-offset.x, -offset.y);
    const cv::Mat truth_img = sat.render(wpx_from_px, m.w, m.h, 2);
    double se = 0;
    std::size_t n = 0;
    for (int y = 0; y < m.h; ++y)
      for (int x = 0; x < m.w; ++x) {
        const std::size_t q = static_cast<std::size_t>(y) * m.w + x;
        if (!m.mask[q]) continue;
        const cv::Vec3b t = truth_img.at<cv::Vec3b>(y, x);
        for (int c = 0; c < 3; ++c) se += std::pow(static_cast<double>(m.rgb[3 * q + c]) - t[c], 2);
        ++n;
      }
    CHECK(n > static_cast<std::size_t>(m.w) * m.h / 2);
    return 10 * std::log10(255.0 * 255.0 / (se / (3.0 * n)));
  };
  const double p_reg = psnr("reg.tif", mean);
  StitchOptions ot = o;
  ot.register_tiles = false;
  ot.pattern.clear();
  ot.index = "mis/tiles/utm-en/truth.csv";
  ot.output = "truth.tif";
  stitch(ot);
  const double p_truth = psnr("truth.tif", {0, 0});
  StitchOptions on = o;
  on.register_tiles = false;
  on.output = "nominal.tif";
  stitch(on);
  const double p_nominal = psnr("nominal.tif", {0, 0});
  INFO("mosaic vs world render: PSNR " << p_reg << " dB registered, " << p_truth << " dB at the true positions, "
                                       << p_nominal << " dB unregistered");
  CHECK(p_reg >= 40);
}

TEST_CASE("utm-en names: mosaic georeference agrees with PROJ's cs2cs within 1 cm", "[stitch]") {
  StitchOptions o = utmEnTiles(test::synthSmall() / "tiles/utm-en", "utm.tif");
  o.blend = BlendMode::kLast;
  const auto rep = stitch(o);
  // The first tile (sorted names) is centred on its UTM name; our grid is on its pixel grid.
  std::vector<fs::path> names;
  for (auto& e : fs::directory_iterator(o.input))
    if (e.path().extension() == ".png") names.push_back(e.path());
  std::sort(names.begin(), names.end());
  const std::string stem = names[0].stem().string();
  const auto en = split(stem, '_');
  const auto cs =
      runCommand("echo " + std::string(en[0]) + " " + std::string(en[1]) + " | cs2cs -f %.6f EPSG:32630 EPSG:3857");
  REQUIRE(cs.exit_code == 0);
  const auto xy = splitWhitespace(cs.out);
  const double cx = parseDouble(xy[0], "t", "x"), cy = parseDouble(xy[1], "t", "y");
  const auto gt = rep["grid"]["geotransform"];
  const double res = gt[1].get<double>();
  // Tile centre = (300, 300) px from its corner; its corner sits an integer number of px from ours.
  const double kx = (cx - 300 * res - gt[0].get<double>()) / res, ky = (gt[3].get<double>() - (cy + 300 * res)) / res;
  CHECK(std::abs(kx - std::round(kx)) * res <= 0.01);
  CHECK(std::abs(ky - std::round(ky)) * res <= 0.01);
  CHECK(runCommand("gdalinfo utm.tif").out.find("Pseudo-Mercator") != std::string::npos);
}

namespace {
// Debian's real rasters (r-cran-rgdal: an aerial photo of Chicago in NAD27 / Illinois East;
// r-cran-stars: Landsat 7 in SIRGAS 2000 / UTM 25S), fetched once with apt-get download +
// dpkg-deb -x, as 8-bit copies of their first (up to 3) bands. Empty when offline.
std::vector<fs::path> realRasters() {
  const fs::path cache = fs::path(CVML_TEST_CACHE_DIR) / "debian-rasters";
  std::vector<fs::path> out;
  for (const auto& [pkg, inner] : std::vector<std::pair<std::string, std::string>>{
           {"r-cran-rgdal", "pictures/SP27GTIF.TIF"}, {"r-cran-stars", "tif/L7_ETMs.tif"}}) {
    const fs::path dst = cache / pkg;
    const fs::path file = dst / inner;
    if (!fs::exists(file)) {
      fs::create_directories(dst);
      runCommand("cd " + dst.string() + " && apt-get download " + pkg + " >/dev/null 2>&1 && dpkg-deb -x " + pkg +
                 "_*.deb x >/dev/null 2>&1");
      const auto found = runCommand("find " + dst.string() + "/x -path '*" + inner + "' | head -1");
      if (!trim(found.out).empty()) {
        fs::create_directories(file.parent_path());
        fs::copy_file(std::string(trim(found.out)), file, fs::copy_options::overwrite_existing);
      }
    }
    if (!fs::exists(file)) {
      WARN(pkg << " could not be downloaded: skipped");
      continue;
    }
    const std::string rgb = "src_" + std::to_string(out.size()) + ".tif";
    const auto bands = runCommand("gdalinfo " + file.string() + " | grep -c '^Band '");
    const std::string sel = std::atoi(bands.out.c_str()) >= 3 ? "-b 1 -b 2 -b 3" : "-b 1";
    REQUIRE(runCommand("gdal_translate -q -ot Byte " + sel + " " + file.string() + " " + rgb).exit_code == 0);
    out.push_back(rgb);
  }
  if (out.empty()) WARN("no real rasters available offline");
  return out;
}
}  // namespace

TEST_CASE("real aerial and Landsat GeoTIFFs cut into tiles stitch back identically", "[stitch][real]") {
  const auto sources = realRasters();
  for (std::size_t k = 0; k < sources.size(); ++k) {
    INFO(sources[k].string());
    const std::string dir = "real_tiles_" + std::to_string(k);
    cutTiles(sources[k], dir, 3, 37, [](int) { return 0; });
    StitchOptions o;
    o.input = dir;
    o.output = "real_" + std::to_string(k) + ".tif";
    o.blend = BlendMode::kFeather;
    stitch(o);
    const Image a = load(o.output), b = load(sources[k]);
    CHECK(a.gt == b.gt);
    CHECK(test::bytesDiffer(a.rgb, b.rgb) == "");
  }
}

TEST_CASE("real imagery tiles reprojected to EPSG:3857 match gdalwarp of the whole image", "[stitch][real][warp]") {
  // gdalwarp on the uncut image defines the grid (its own suggestion, passed back to cvml-stitch
  // as --bbox/--tr) and the truth; the tiles overlap by 37 px, more than any kernel needs, so
  // the mosaic must equal the warp of the whole. Both sides use the exact transformer (-et 0):
  // with gdalwarp's default 0.125 px approximation the coordinates depend on how the output is
  // chunked, and 25 % of these pixels would differ by more than 1 DN on either side's whim.
  const auto sources = realRasters();
  for (std::size_t k = 0; k < sources.size(); ++k) {
    const std::string dir = "real_tiles_" + std::to_string(k);
    cutTiles(sources[k], dir, 3, 37, [](int) { return 0; });
    for (const std::string method : {"near", "bilinear", "cubic"}) {
      INFO(sources[k].string() << ", " << method);
      const std::string ref = "ref_" + std::to_string(k) + "_" + method + ".tif";
      REQUIRE(runCommand("gdalwarp -q -t_srs EPSG:3857 -r " + method + " -et 0 -dstalpha " + sources[k].string() + " " +
                         ref)
                  .exit_code == 0);
      const RasterReader rr(ref, "test");
      const auto g = rr.geoTransform().toGdal();
      StitchOptions o;
      o.input = dir;
      o.output = "warped_" + std::to_string(k) + "_" + method + ".tif";
      o.dst_crs = "EPSG:3857";
      o.tr = std::array<double, 2>{g[1], -g[5]};
      o.bbox = std::array<double, 4>{g[0], g[3] + rr.height() * g[5], g[0] + rr.width() * g[1], g[3]};
      o.resample = method;
      o.warp_error_px = 0;
      o.threads = 2;
      const auto rep = stitch(o);
      for (const auto& in : rep["inputs"]) CHECK(in["placement"] == "warp");
      const Image a = load(o.output), b = load(ref);
      REQUIRE(a.w == b.w);
      REQUIRE(a.h == b.h);
      for (int i = 0; i < 6; ++i) CHECK(std::abs(a.gt[i] - b.gt[i]) <= 1e-9 * std::max(1.0, std::abs(b.gt[i])));
      std::size_t both = 0, close = 0, mask_same = 0;
      int worst = 0;
      for (std::size_t q = 0; q < a.mask.size(); ++q) {
        mask_same += (a.mask[q] != 0) == (b.mask[q] != 0);
        if (!a.mask[q] || !b.mask[q]) continue;
        ++both;
        int d = 0;
        for (int c = 0; c < 3; ++c) d = std::max(d, std::abs(a.rgb[3 * q + c] - b.rgb[3 * q + c]));
        close += d <= 1;
        worst = std::max(worst, d);
      }
      INFO(both << " px in both, " << both - close << " differ by > 1 DN (worst " << worst << ")");
      CHECK(both > a.mask.size() / 2);
      CHECK(static_cast<double>(mask_same) >= 0.999 * static_cast<double>(a.mask.size()));
      CHECK(static_cast<double>(close) >= 0.999 * static_cast<double>(both));
    }
  }
}

TEST_CASE("mixed CRSs and pixel sizes: aligned tiles copied, the others through the warper", "[stitch][warp]") {
  const fs::path piece = worldSubset();
  cutTiles(piece, "tiles", 2, 40, [](int) { return 0; });
  const Image orig = load(piece);
  const double res = orig.gt[1];
  // tile_1_1 arrives in EPSG:4326 and tile_0_1 at twice the pixel size.
  REQUIRE(runCommand("gdalwarp -q -t_srs EPSG:4326 -r bilinear tiles/tile_1_1.tif geo.tif").exit_code == 0);
  fs::rename("geo.tif", "tiles/tile_1_1.tif");
  REQUIRE(runCommand("gdalwarp -q -tr " + formatDouble(2 * res) + " " + formatDouble(2 * res) +
                     " -r average tiles/tile_0_1.tif coarse.tif")
              .exit_code == 0);
  fs::rename("coarse.tif", "tiles/tile_0_1.tif");
  StitchOptions o;
  o.input = "tiles";
  o.output = "mixed.tif";
  o.dst_crs = "EPSG:3857";
  o.threads = 2;
  // Different pixel sizes need an explicit --resample.
  try {
    stitch(o);
    FAIL("no error for tiles of different pixel sizes");
  } catch (const Error& e) {
    CHECK(std::string(e.what()).find("tile tile_0_1.tif: pixel size") != std::string::npos);
    CHECK(std::string(e.what()).find("give --resample METHOD") != std::string::npos);
  }
  CHECK_FALSE(fs::exists("mixed.tif"));
  o.resample = "bilinear";
  o.warp_error_px = 0;
  o.blend = BlendMode::kFirst;
  const auto rep = stitch(o);
  std::map<std::string, std::string> placement;
  for (const auto& in : rep["inputs"]) placement[in["path"]] = in["placement"];
  CHECK(placement ==
        std::map<std::string, std::string>{
            {"tile_0_0.tif", "copy"}, {"tile_0_1.tif", "warp"}, {"tile_1_0.tif", "copy"}, {"tile_1_1.tif", "warp"}});
  CHECK(rep["grid"]["geotransform"][1].get<double>() == Approx(res).epsilon(1e-12));
  const Image a = load("mixed.tif");
  REQUIRE(a.w == orig.w);
  REQUIRE(a.h == orig.h);
  CHECK(a.gt == orig.gt);
  // Copied tiles: the original's bytes. Where only tile_1_1 reaches (first wins: below and right
  // of the others), gdalwarp of that one file onto the same grid.
  const int tw = (orig.w + 40) / 2, th = (orig.h + 40) / 2;
  bool copied_equal = true;
  for (int y = 0; y < th; ++y)
    for (int x = 0; x < tw * 3; ++x)
      copied_equal &=
          a.rgb[static_cast<std::size_t>(y) * orig.w * 3 + x] == orig.rgb[static_cast<std::size_t>(y) * orig.w * 3 + x];
  CHECK(copied_equal);
  const double x1 = orig.gt[0] + orig.w * res, y1 = orig.gt[3] - orig.h * res;
  REQUIRE(runCommand("gdalwarp -q -t_srs EPSG:3857 -r bilinear -et 0 -dstalpha -tr " + formatDouble(res) + " " +
                     formatDouble(res) + " -te " + formatDouble(orig.gt[0]) + " " + formatDouble(y1) + " " +
                     formatDouble(x1) + " " + formatDouble(orig.gt[3]) + " tiles/tile_1_1.tif ref11.tif")
              .exit_code == 0);
  const Image r = load("ref11.tif");
  std::size_t n = 0, close = 0;
  for (int y = th + 2; y < orig.h; ++y)
    for (int x = tw + 2; x < orig.w; ++x) {
      const std::size_t q = static_cast<std::size_t>(y) * orig.w + x;
      if (!r.mask[q] || !a.mask[q]) continue;
      ++n;
      int d = 0;
      for (int c = 0; c < 3; ++c) d = std::max(d, std::abs(a.rgb[3 * q + c] - r.rgb[3 * q + c]));
      close += d <= 1;
    }
  INFO(n << " px compared, " << n - close << " differ by > 1 DN");
  CHECK(n > static_cast<std::size_t>((orig.w - tw) * (orig.h - th)) / 2);
  CHECK(static_cast<double>(close) >= 0.999 * static_cast<double>(n));
  // Registration needs one grid.
  o.register_tiles = true;
  o.output = "reg.tif";
  CHECK_THROWS_WITH(stitch(o), Catch::Contains("--register: tile tile_0_1.tif would be reprojected or resampled"));
}

TEST_CASE("names that are not UTF-8 still give a valid report (the stitch_gcp fuzz finding)", "[stitch][gcp]") {
  // An 8 x 8 tile in a local frame and control points whose name holds the byte 0xA4: the report's
  // JSON writer threw nlohmann's type_error (not a cvml::Error) after the mosaic was written.
  fs::create_directories("t");
  const fs::path piece = worldSubset();
  REQUIRE(
      runCommand("gdal_translate -q -of PNG -srcwin 0 0 8 8 " + piece.string() + " t/a.png && rm -f t/a.png.aux.xml")
          .exit_code == 0);
  std::ofstream("index.csv") << "file,crs,x0,y0,resolution\na.png,local,0,0,1\n";
  std::ofstream("points.csv")
      << "col,row,x,y,name\n0,0,500000,5700000,n\xa4w\n8,0,500008,5700000,ne\n0,8,500000,5699992,sw\n";
  const auto r = runCommand((test::toolsDir() / "cvml-stitch").string() +
                            " t -o g.tif --index index.csv --gcp points.csv --gcp-crs EPSG:32630 --blend last --quiet");
  CHECK(r.exit_code == 0);
  const auto rep = nlohmann::json::parse(readFile("g.tif.json", "t"));
  CHECK(rep["gcp"]["points"][0]["name"] == "n\xef\xbf\xbdw");  // U+FFFD in place of the byte
  CHECK(runCommand("gdalinfo g.tif").out.find("UTM zone 30N") != std::string::npos);
}

TEST_CASE("control points (--gcp) georeference tiles that carry only relative positions", "[stitch][gcp]") {
  // The truth index (EPSG:3857) and the same tiles in a local frame: translated and in pixel units.
  const fs::path tiles = test::synthSmall() / "tiles/utm-en";
  const auto lines = readLines(tiles / "truth.csv", "t");
  REQUIRE(lines.size() > 10);
  const auto f1 = split(lines[1], ',');
  const double X0 = parseDouble(f1[4], "t", "gt0") + 1234.5, Y0 = parseDouble(f1[7], "t", "gt3") - 777.25,
               res = parseDouble(f1[5], "t", "gt1");
  std::ostringstream local;
  local << "file,crs,width,height,gt0,gt1,gt2,gt3,gt4,gt5\n";
  std::map<std::string, Vec2> corner;  // each tile's (0,0) corner, EPSG:3857
  for (std::size_t i = 1; i < lines.size(); ++i) {
    const auto f = split(lines[i], ',');
    const double gx = parseDouble(f[4], "t", "gt0"), gy = parseDouble(f[7], "t", "gt3");
    corner[std::string(f[0])] = {gx, gy};
    local << f[0] << ",local," << f[2] << "," << f[3] << "," << formatDouble((gx - X0) / res) << ",1,0,"
          << formatDouble((gy - Y0) / res) << ",0,-1\n";
  }
  std::ofstream("local.csv") << local.str();
  StitchOptions t;
  t.input = tiles;
  t.index = tiles / "truth.csv";
  t.output = "truth.tif";
  t.blend = BlendMode::kLast;
  const auto rt = stitch(t);
  const auto tg = rt["grid"]["geotransform"].get<std::array<double, 6>>();
  const Affine2 world_from_px = Affine2::fromGdal(tg);
  // Five control points on the mosaic, one given in a tile's own pixels.
  const int W = rt["grid"]["width"], H = rt["grid"]["height"];
  std::ostringstream gcp;
  gcp << "# control points: mosaic or tile pixels -> EPSG:3857\nname,tile,col,row,x,y\n";
  for (const Vec2 p : {Vec2{10, 20}, Vec2{W - 5.0, 12}, Vec2{W / 2.0, H / 2.0}, Vec2{15, H - 9.0}}) {
    const Vec2 w = world_from_px * p;
    gcp << "p" << p.x << ",," << formatDouble(p.x) << "," << formatDouble(p.y) << "," << formatDouble(w.x) << ","
        << formatDouble(w.y) << "\n";
  }
  const auto& [tname, tc] = *std::next(corner.begin(), 7);
  const Vec2 in_tile{123.5, 456.25};
  const Vec2 w_tile{tc.x + in_tile.x * res, tc.y - in_tile.y * res};
  gcp << "in_tile," << tname << "," << formatDouble(in_tile.x) << "," << formatDouble(in_tile.y) << ","
      << formatDouble(w_tile.x) << "," << formatDouble(w_tile.y) << "\n";
  std::ofstream("gcp.csv") << gcp.str();
  StitchOptions o = t;
  o.index = "local.csv";
  o.output = "gcp.tif";
  o.gcp = "gcp.csv";
  o.gcp_crs = "EPSG:3857";
  const auto rg = stitch(o);
  const auto gg = rg["grid"]["geotransform"].get<std::array<double, 6>>();
  // Corners within 1 mm of the truth mosaic's, pixels identical.
  for (const Vec2 c : {Vec2{0, 0}, Vec2{double(W), 0}, Vec2{0, double(H)}, Vec2{double(W), double(H)}}) {
    const Vec2 a = Affine2::fromGdal(gg) * c, b = world_from_px * c;
    CHECK(std::hypot(a.x - b.x, a.y - b.y) <= 1e-3);
  }
  CHECK(rg["gcp"]["rms"].get<double>() <= 1e-6);
  CHECK(rg["gcp"]["outliers"].empty());
  CHECK(rg["grid"]["epsg"] == 3857);
  CHECK(test::bytesDiffer(load("gcp.tif").rgb, load("truth.tif").rgb) == "");
  CHECK(runCommand("gdalinfo gcp.tif").out.find("Pseudo-Mercator") != std::string::npos);
  // One wrong point (30 m off): warned, listed, and the fit still close (rms reported).
  std::ofstream("gcp.csv", std::ios::app)
      << "bad,," << W / 3 << "," << H / 3 << "," << formatDouble((world_from_px * Vec2{W / 3.0, H / 3.0}).x + 30) << ","
      << formatDouble((world_from_px * Vec2{W / 3.0, H / 3.0}).y) << "\n";
  const auto r = runCommand((test::toolsDir() / "cvml-stitch").string() + " " + tiles.string() +
                            " --index local.csv --gcp gcp.csv --gcp-crs EPSG:3857 -o gcp2.tif");
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(r.err.find("control point bad (gcp.csv)") != std::string::npos);
  const auto rep2 = nlohmann::json::parse(readFile("gcp2.tif.json", "t"));
  CHECK(rep2["gcp"]["outliers"] == nlohmann::json::array({"bad"}));
  // Collinear points: refused, naming the file.
  std::ofstream("line.csv") << "col,row,x,y\n0,0,0,0\n1,1,1,1\n2,2,2,2\n";
  o.gcp = "line.csv";
  o.output = "line.tif";
  CHECK_THROWS_WITH(stitch(o), Catch::Contains("line.csv: "));
  CHECK_FALSE(fs::exists("line.tif"));
}

TEST_CASE("name templates (--pattern) with named fields give the presets' georeference", "[stitch][pattern]") {
  const fs::path root = test::synthSmall() / "tiles";
  const auto same = [](const nlohmann::json& a, const nlohmann::json& b) {
    for (int k = 0; k < 6; ++k)
      CHECK(std::abs(a["grid"]["geotransform"][k].get<double>() - b["grid"]["geotransform"][k].get<double>()) <=
            1e-9 * 2e7);
    CHECK(a["grid"]["width"] == b["grid"]["width"]);
    CHECK(a["grid"]["height"] == b["grid"]["height"]);
  };
  // The preset's tiles copied under new names into `dir`, stitched through `pattern`: the same
  // grid and the same pixels as the preset gives.
  const auto sameThroughTemplate = [&](const StitchOptions& preset, const std::string& dir, const std::string& pattern,
                                       const std::function<std::string(const std::string& stem)>& rename) {
    fs::create_directories(dir);
    for (auto& e : fs::directory_iterator(preset.input))
      if (e.path().extension() == ".png") fs::copy_file(e.path(), fs::path(dir) / rename(e.path().stem().string()));
    const auto want = stitch(preset);
    StitchOptions t = preset;
    t.input = dir;
    t.output = dir + ".tif";
    t.pattern = pattern;
    same(stitch(t), want);
    CHECK(test::bytesDiffer(load(t.output).rgb, load(preset.output).rgb) == "");
  };
  // {e}_{n} with a prefix and a free suffix, against the utm-en preset.
  StitchOptions p = utmEnTiles(root / "utm-en", "preset.tif");
  p.blend = BlendMode::kLast;
  sameThroughTemplate(p, "en", "tile_{e}_{n}_{*}.png",
                      [](const std::string& stem) { return "tile_" + stem + "_v2.png"; });
  // {lat},{lon} against the static preset.
  StitchOptions s1;
  s1.input = root / "static";
  s1.output = "static.tif";
  s1.pattern = "static";
  s1.zoom = 20;
  s1.crop_bottom = 22;
  sameThroughTemplate(s1, "ll", "{lat},{lon}.png", [](const std::string& stem) {  // stem: satellite_<lat>_<lon>
    const auto f = split(std::string_view(stem).substr(10), '_');
    return std::string(f[0]) + "," + std::string(f[1]) + ".png";
  });
  // {x0}_{y0}: top-left corners in --src-crs with --resolution, on plain PNGs cut from a GeoTIFF.
  const fs::path piece = worldSubset();
  cutTiles(piece, "cut", 2, 40, [](int) { return 0; });
  fs::create_directories("corner");
  double res = 0;
  for (auto& e : fs::directory_iterator("cut")) {
    const Image im = load(e.path());
    res = im.gt[1];
    REQUIRE(runCommand("gdal_translate -q -of PNG " + e.path().string() + " corner/" + formatDouble(im.gt[0]) + "_" +
                       formatDouble(im.gt[3]) + ".png")
                .exit_code == 0);
  }
  for (auto& e : fs::directory_iterator("corner"))
    if (e.path().extension() != ".png") fs::remove(e.path());  // .aux.xml: the names alone must do
  StitchOptions c;
  c.input = "corner";
  c.output = "corner.tif";
  c.pattern = "{x0}_{y0}.png";
  c.src_crs = "EPSG:3857";
  c.resolution = res;
  stitch(c);
  const Image a = load("corner.tif"), orig = load(piece);
  for (int k = 0; k < 6; ++k) CHECK(std::abs(a.gt[k] - orig.gt[k]) <= 1e-6);
  CHECK(test::bytesDiffer(a.rgb, orig.rgb) == "");
  // Bad templates and names that do not match.
  StitchOptions bad = c;
  bad.output = "bad.tif";
  bad.pattern = "{q}_{y0}.png";
  CHECK_THROWS_WITH(stitch(bad), Catch::Contains("unknown field {q}"));
  bad.pattern = "{x0}.png";
  CHECK_THROWS_WITH(stitch(bad), Catch::Contains("needs exactly one of"));
  bad.pattern = "t_{x0}_{y0}.png";
  CHECK_THROWS_WITH(stitch(bad), Catch::Contains(": name does not match --pattern t_{x0}_{y0}.png"));
  CHECK_FALSE(fs::exists("bad.tif"));
}

TEST_CASE("cvml-stitch bad input: exit code, one line, no output file", "[stitch]") {
  const std::string tool = (test::toolsDir() / "cvml-stitch").string();
  const auto lines = [](const std::string& s) { return std::count(s.begin(), s.end(), '\n'); };
  fs::create_directories("empty");
  auto r = runCommand(tool + " empty -o o.tif");
  CHECK(r.exit_code == 1);
  CHECK(lines(r.err) == 1);
  CHECK(r.err.find("no tiles") != std::string::npos);
  // No georeference and no pattern.
  fs::create_directories("plain");
  fs::copy_file(
      test::synthSmall() / "tiles/xyz/20" /
          fs::directory_iterator(test::synthSmall() / "tiles/xyz/20")->path().filename() /
          fs::directory_iterator(*fs::directory_iterator(test::synthSmall() / "tiles/xyz/20"))->path().filename(),
      "plain/a.png");
  r = runCommand(tool + " plain -o o.tif");
  CHECK(r.exit_code == 1);
  CHECK(r.err.find("tile a.png: no georeference: embed one (GeoTIFF), add a world file + .prj, give --index FILE, or "
                   "--pattern") != std::string::npos);
  // A corrupt tile is named; --skip-bad carries on and lists it.
  const fs::path piece = worldSubset();
  cutTiles(piece, "tiles", 2, 40, [](int) { return 0; });
  std::ofstream("tiles/tile_9_9.tif") << "this is not a TIFF";
  r = runCommand(tool + " tiles -o o.tif");
  CHECK(r.exit_code == 1);
  CHECK(lines(r.err) == 1);
  CHECK(r.err.find("tile tile_9_9.tif: cannot read") != std::string::npos);
  r = runCommand(tool + " tiles -o skip.tif --skip-bad --quiet");
  INFO(r.err);
  CHECK(r.exit_code == 0);
  CHECK(nlohmann::json::parse(readFile("skip.tif.json", "t"))["skipped"].size() == 1);
  fs::remove("tiles/tile_9_9.tif");
  // Mixed CRS.
  REQUIRE(runCommand("gdalwarp -q -t_srs EPSG:4326 tiles/tile_1_1.tif tiles/tile_z.tif").exit_code == 0);
  r = runCommand(tool + " tiles -o o.tif");
  CHECK(r.exit_code == 1);
  CHECK(r.err.find("differs from WGS 84 / Pseudo-Mercator") != std::string::npos);
  fs::remove("tiles/tile_z.tif");
  // Bad options of the grid, the resampling and the control points: one line naming the problem.
  for (const auto& [args, says] :
       std::vector<std::pair<std::string, std::string>>{{"--dst-crs EPSG:99999", "CRS 'EPSG:99999' is not recognised"},
                                                        {"--resample bogus", "--resample bogus: unknown"},
                                                        {"--tr -1", "--tr must be positive"},
                                                        {"--gcp missing.csv", "missing.csv"},
                                                        {"--pattern 'x_{q}.png'", "unknown field {q}"}}) {
    INFO(args);
    r = runCommand(tool + " tiles -o o.tif " + args);
    CHECK(r.exit_code == 1);
    CHECK(lines(r.err) == 1);
    CHECK(r.err.find(says) != std::string::npos);
  }
  // Unwritable output: fails before any work.
  r = runCommand(tool + " tiles -o no/such/dir/o.tif");
  CHECK(r.exit_code == 1);
  CHECK(r.err == "cvml-stitch: stitch: output no/such/dir/o.tif: folder no/such/dir does not exist\n");
  // Existing output without --overwrite.
  r = runCommand(tool + " tiles -o skip.tif");
  CHECK(r.exit_code == 1);
  CHECK(r.err.find("already exists (use --overwrite") != std::string::npos);
  CHECK_FALSE(fs::exists("o.tif"));
  CHECK_FALSE(fs::exists("o.tif.json"));
  for (auto& e : fs::directory_iterator(".")) CHECK(e.path().filename().string().find("cvml-tmp") == std::string::npos);
  CHECK(runCommand(tool + " tiles -o m.tif --overwrite --quiet").exit_code == 0);
}

TEST_CASE("holes stay nodata in the mask band", "[stitch]") {
  const fs::path piece = worldSubset();
  cutTiles(piece, "tiles", 3, 60, [](int) { return 0; });
  fs::remove("tiles/tile_1_1.tif");  // the middle tile: a hole
  StitchOptions o;
  o.input = "tiles";
  o.output = "holes.tif";
  const auto rep = stitch(o);
  CHECK(rep["coverage"].get<double>() < 0.95);
  const Image im = load("holes.tif");
  CHECK(im.mask[static_cast<std::size_t>(im.h / 2) * im.w + im.w / 2] == 0);
  CHECK(im.mask[10] == 255);
}

#include <sys/resource.h>

TEST_CASE("Oxford scale: cvml-synth --size oxford tiles stitch with peak RSS <= 1 GB", "[stitch][oxford]") {
  // ~2250 tiles of 600 x 600 on a 40 m UTM grid over the seed's map area (about 21k x 24k px out).
  const std::string synth = (test::toolsDir() / "cvml-synth").string();
  REQUIRE(runCommand(synth + " -o ox --size oxford --parts tiles --schemes utm-en --point-sampling --threads 2 --quiet")
              .exit_code == 0);
  const std::string stitch_cmd =
      (test::toolsDir() / "cvml-stitch").string() +
      " ox/tiles/utm-en --pattern utm-en --src-crs EPSG:32630 --zoom 20 -o ox.tif --threads 2 --quiet";
  REQUIRE(runCommand(stitch_cmd).exit_code == 0);
  // The largest child so far is the stitcher (cvml-synth streams: ~100 MB).
  rusage ru{};
  getrusage(RUSAGE_CHILDREN, &ru);
  const double peak_mb = ru.ru_maxrss / 1024.0;
  const auto rep = nlohmann::json::parse(readFile("ox.tif.json", "t"));
  INFO("peak RSS " << peak_mb << " MB for " << rep["grid"]["width"] << " x " << rep["grid"]["height"] << " px");
  CHECK(rep["grid"]["width"].get<int>() * static_cast<double>(rep["grid"]["height"].get<int>()) > 4e8);
  CHECK(peak_mb <= 1024);
  fs::remove_all("ox");
}

TEST_CASE("static-map names and the truth index give the same mosaic, and a COG has overviews", "[stitch]") {
  const fs::path tiles = test::synthSmall() / "tiles/static";
  StitchOptions a;
  a.input = tiles;
  a.output = "names.tif";
  a.pattern = "static";
  a.zoom = 20;
  a.crop_bottom = 22;  // the logo strip cvml-synth draws
  const auto ra = stitch(a);
  StitchOptions b = a;
  b.pattern.clear();
  b.index = tiles / "truth.csv";
  b.output = "index.tif";
  const auto rb = stitch(b);
  for (int k = 0; k < 6; ++k)
    CHECK(std::abs(ra["grid"]["geotransform"][k].get<double>() - rb["grid"]["geotransform"][k].get<double>()) <= 1e-6);
  const Image ia = load("names.tif"), ib = load("index.tif");
  REQUIRE(ia.w == ib.w);
  std::size_t differ = 0;
  for (std::size_t i = 0; i < ia.rgb.size(); ++i) differ += std::abs(ia.rgb[i] - ib.rgb[i]) > 1;
  CHECK(differ <= ia.rgb.size() / 1000);
  // The other index layouts: centre + resolution, corner + resolution, lat/lon/zoom.
  {
    const auto lines = readLines(tiles / "truth.csv", "t");
    std::ostringstream centre, corner, latlon;
    centre << "file,crs,cx,cy,resolution\n";
    corner << "file,crs,x0,y0,resolution\n";
    latlon << "file,lat,lon,zoom,scale\n";
    for (std::size_t i = 1; i < lines.size(); ++i) {
      const auto f = split(lines[i], ',');
      const double w = parseDouble(f[2], "t", "w"), h = parseDouble(f[3], "t", "h"), x0 = parseDouble(f[4], "t", "gt0"),
                   r = parseDouble(f[5], "t", "gt1"), y0 = parseDouble(f[7], "t", "gt3");
      centre << f[0] << ",EPSG:3857," << formatDouble(x0 + 0.5 * w * r) << "," << formatDouble(y0 - 0.5 * h * r) << ","
             << formatDouble(r) << "\n";
      corner << f[0] << ",EPSG:3857," << formatDouble(x0) << "," << formatDouble(y0) << "," << formatDouble(r) << "\n";
      const auto ll = split(std::string_view(f[0]).substr(10, f[0].size() - 14), '_');  // satellite_<lat>_<lon>.png
      latlon << f[0] << "," << ll[0] << "," << ll[1] << ",20,1\n";
    }
    std::ofstream("centre.csv") << centre.str();
    std::ofstream("corner.csv") << corner.str();
    std::ofstream("latlon.csv") << latlon.str();
    for (const char* idx : {"centre.csv", "corner.csv", "latlon.csv"}) {
      INFO(idx);
      StitchOptions d = b;
      d.index = idx;
      d.output = std::string(idx) + ".tif";
      const auto rd = stitch(d);
      for (int k = 0; k < 6; ++k)
        CHECK(std::abs(rd["grid"]["geotransform"][k].get<double>() - rb["grid"]["geotransform"][k].get<double>()) <=
              1e-6);
      CHECK(test::bytesDiffer(load(d.output).rgb, (std::string(idx) == "latlon.csv" ? ia.rgb : ib.rgb)) == "");
    }
    std::ofstream("bad_index.csv") << "file,where\na.png,here\n";
    StitchOptions e = b;
    e.index = "bad_index.csv";
    e.output = "bad_index.tif";
    CHECK_THROWS_WITH(stitch(e), Catch::Contains("bad_index.csv:1: index header needs file and one of"));
    CHECK_FALSE(fs::exists("bad_index.tif"));
  }
  StitchOptions c;
  c.input = test::synthSmall() / "tiles/xyz";
  c.recursive = true;
  c.pattern = "xyz";
  c.output = "cog.tif";
  c.cog = true;
  stitch(c);
  const auto info = runCommand("gdalinfo cog.tif");
  CHECK(info.out.find("LAYOUT=COG") != std::string::npos);
  CHECK(info.out.find("Overviews:") != std::string::npos);
  CHECK_FALSE(fs::exists("cog.tif.cvml-gtiff.tif"));
}

namespace {
// 2 x 2 overlapping tiles of the world (tif/tile_<r>_<c>.tif), and the same tiles as PNG + world
// file (.wld) + .prj in png/, as the seed's downloads are (GDAL's .aux.xml removed).
void pngTilesWithWorldFiles() {
  cutTiles(worldSubset(), "tif", 2, 40, [](int) { return 0; });
  fs::create_directories("png");
  for (const char* t : {"tile_0_0", "tile_0_1", "tile_1_0", "tile_1_1"})
    REQUIRE(runCommand(std::string("gdal_translate -q -of PNG -co WORLDFILE=YES tif/") + t + ".tif png/" + t + ".png")
                .exit_code == 0);
  for (const auto& e : fs::directory_iterator("png"))
    if (e.path().extension() == ".xml") fs::remove(e.path());
}
}  // namespace

TEST_CASE("cvml-stitch reads world files strictly and says what is wrong with a tile", "[stitch]") {
  const std::string tool = (test::toolsDir() / "cvml-stitch").string();
  pngTilesWithWorldFiles();
  auto r = runCommand(tool + " png -o good.tif --src-crs EPSG:3857 --quiet");
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  const std::string wld = readFile("png/tile_1_1.wld", "t");
  const auto lines = readLines("png/tile_1_1.wld", "t");
  REQUIRE(lines.size() == 6);
  struct Case {
    std::string content, message;
  };
  const std::vector<Case> cases = {
      {lines[0] + "\n" + lines[1] + "\nseventy\n" + lines[3] + "\n" + lines[4] + "\n" + lines[5] + "\n",
       "png/tile_1_1.wld:3: 'seventy' is not a number (a world file has six)"},
      {lines[0] + "\n" + lines[1] + "\n" + lines[2] + "\n",
       "png/tile_1_1.wld: 3 values; a world file has six (A D B E C F)"},
      {"nan\n" + lines[1] + "\n" + lines[2] + "\n" + lines[3] + "\n" + lines[4] + "\n" + lines[5] + "\n",
       "png/tile_1_1.wld:1: 'nan' is not a number"},
      {"0\n" + lines[1] + "\n" + lines[2] + "\n" + lines[3] + "\n" + lines[4] + "\n" + lines[5] + "\n",
       "png/tile_1_1.wld: a pixel size (line 1 or 4) is zero"},
  };
  for (const auto& c : cases) {
    std::ofstream("png/tile_1_1.wld", std::ios::trunc) << c.content;
    r = runCommand(tool + " png -o bad.tif --src-crs EPSG:3857");
    INFO(c.content);
    CHECK(r.exit_code == 1);
    CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
    CHECK_THAT(r.err, Catch::StartsWith("cvml-stitch: stitch: " + c.message));
    CHECK_FALSE(fs::exists("bad.tif"));
  }
  // --skip-bad goes on without that tile and says so on stderr.
  r = runCommand(tool + " png -o skipped.tif --src-crs EPSG:3857 --skip-bad");
  CHECK(r.exit_code == 0);
  CHECK_THAT(r.err, Catch::Contains("png/tile_1_1.wld: a pixel size (line 1 or 4) is zero (skipped)"));
  std::ofstream("png/tile_1_1.wld", std::ios::trunc) << wld;
  // An empty tile file.
  std::ofstream("png/tile_2_2.png");
  r = runCommand(tool + " png -o bad.tif --src-crs EPSG:3857");
  CHECK(r.exit_code == 1);
  CHECK_THAT(r.err,
             Catch::StartsWith("cvml-stitch: stitch: tile tile_2_2.png: cannot read: the file is empty (0 bytes)"));
  r = runCommand(tool + " png -o skipped2.tif --src-crs EPSG:3857 --skip-bad");
  CHECK(r.exit_code == 0);
  CHECK_THAT(r.err, Catch::Contains("tile tile_2_2.png: cannot read: the file is empty (0 bytes) (skipped)"));
}

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

namespace {

// A PNG whose header claims width x height RGB pixels, followed by a few bytes of image data and
// the end chunk: a decompression bomb's header in a file of a hundred bytes (GDAL opens it from
// its header; decoding it would need width * height * 3 bytes).
void writePngBomb(const fs::path& p, std::uint32_t width, std::uint32_t height) {
  const auto crc32 = [](const std::string& s) {
    std::uint32_t c = 0xFFFFFFFFu;
    for (unsigned char b : s) {
      c ^= b;
      for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
    }
    return c ^ 0xFFFFFFFFu;
  };
  const auto be32 = [](std::uint32_t v) { return std::string{char(v >> 24), char(v >> 16), char(v >> 8), char(v)}; };
  std::string png = "\x89PNG\r\n\x1a\n";
  const auto chunk = [&](const std::string& type, const std::string& data) {
    png += be32(static_cast<std::uint32_t>(data.size())) + type + data + be32(crc32(type + data));
  };
  chunk("IHDR", be32(width) + be32(height) + std::string{8, 2, 0, 0, 0});  // 8-bit RGB
  chunk("IDAT", std::string("\x78\x9c\x63\x00\x00\x00\x01\x00\x01", 9));   // a zlib stream of one 0 byte
  chunk("IEND", "");
  std::ofstream(p, std::ios::binary) << png;
}

struct Measured {
  int exit_code = -1;
  std::string err;
  double peak_mb = 0;  // the child's own peak RSS (wait4), MB
};

// Runs a tool directly (no shell), stderr captured, and measures that one process's peak RSS
// (through cvml-test-peak-rss: a child forked from this test process would count its memory).
Measured runMeasured(const std::vector<std::string>& argv) {
  const fs::path err_file = "measured.stderr", rss_file = "measured.rss";
  fs::remove(rss_file);
  const pid_t pid = ::fork();
  if (pid == 0) {
    const int fd = ::open(err_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    ::dup2(fd, 2);
    std::vector<std::string> full = {(test::toolsDir() / "cvml-test-peak-rss").string(), rss_file.string()};
    full.insert(full.end(), argv.begin(), argv.end());
    std::vector<char*> args;
    for (const auto& a : full) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    ::execv(args[0], args.data());
    ::_exit(127);
  }
  int status = 0;
  ::waitpid(pid, &status, 0);
  Measured m;
  m.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  m.err = readFile(err_file, "test");
  m.peak_mb = fs::exists(rss_file) ? std::stod(readFile(rss_file, "test")) / 1024.0 : 1e9;
  return m;
}

}  // namespace

TEST_CASE("cvml-stitch refuses a decompression bomb and a continent-wide grid from headers, in little memory",
          "[stitch][limits]") {
  const std::string tool = (test::toolsDir() / "cvml-stitch").string();
  pngTilesWithWorldFiles();
  auto good = runMeasured({tool, "png", "-o", "good.tif", "--src-crs", "EPSG:3857", "--quiet"});
  INFO(good.err);
  REQUIRE(good.exit_code == 0);
  const auto good_report = nlohmann::json::parse(readFile("good.tif.json", "t"));

  // The bomb: a 5th tile, 60000 x 60000 px by its header (10 GB decoded), beside the others.
  writePngBomb("png/bomb.png", 60000, 60000);
  fs::copy_file("png/tile_0_0.wld", "png/bomb.wld");
  REQUIRE(fs::file_size("png/bomb.png") < 200);
  auto r = runMeasured({tool, "png", "-o", "bomb.tif", "--src-crs", "EPSG:3857"});
  INFO(r.err);
  CHECK(r.exit_code == 1);
  CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  CHECK_THAT(r.err,
             Catch::StartsWith("cvml-stitch: stitch: tile bomb.png: 60000 x 60000 px decode to 10300 MB, more than "
                               "--max-memory 256 MB"));
  CHECK(r.peak_mb < 100);
  CHECK_FALSE(fs::exists("bomb.tif"));
  // --skip-bad leaves it out of the grid: the mosaic of the four good tiles.
  r = runMeasured({tool, "png", "-o", "skipped.tif", "--src-crs", "EPSG:3857", "--skip-bad"});
  CHECK(r.exit_code == 0);
  CHECK_THAT(r.err,
             Catch::Contains("tile bomb.png: 60000 x 60000 px decode to 10300 MB") && Catch::Contains("(skipped)"));
  const auto skipped_report = nlohmann::json::parse(readFile("skipped.tif.json", "t"));
  CHECK(skipped_report["grid"]["width"] == good_report["grid"]["width"]);
  CHECK(skipped_report["grid"]["height"] == good_report["grid"]["height"]);
  fs::remove("png/bomb.png");
  fs::remove("png/bomb.wld");

  // A tile georeferenced a continent away (its world file moved by 2e5 px east and south): the
  // union of the tiles is a grid of ~4e10 px, refused before anything is allocated.
  const auto lines = readLines("png/tile_1_1.wld", "t");
  REQUIRE(lines.size() == 6);
  const double px = std::stod(lines[0]), py = std::stod(lines[3]);
  std::ofstream("png/tile_1_1.wld", std::ios::trunc) << lines[0] << "\n"
                                                     << lines[1] << "\n"
                                                     << lines[2] << "\n"
                                                     << lines[3] << "\n"
                                                     << formatDouble(std::stod(lines[4]) + 2e5 * px) << "\n"
                                                     << formatDouble(std::stod(lines[5]) + 2e5 * py) << "\n";
  r = runMeasured({tool, "png", "-o", "far.tif", "--src-crs", "EPSG:3857"});
  CHECK(r.exit_code == 1);
  CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  CHECK_THAT(r.err, Catch::StartsWith("cvml-stitch: stitch: output grid of ") &&
                        Catch::Contains("is more than --max-pixels 4000000000: check the tiles' georeference"));
  CHECK(r.peak_mb < 100);
  CHECK_FALSE(fs::exists("far.tif"));
  // The limit is the option's: the four good tiles (a grid of W x H px) pass at W * H and are
  // refused one pixel below it.
  {
    std::ofstream f("png/tile_1_1.wld", std::ios::trunc);
    for (std::size_t i = 0; i < lines.size(); ++i) f << lines[i] << "\n";
  }
  const double area = good_report["grid"]["width"].get<double>() * good_report["grid"]["height"].get<double>();
  r = runMeasured(
      {tool, "png", "-o", "exact.tif", "--src-crs", "EPSG:3857", "--max-pixels", formatDouble(area), "--quiet"});
  CHECK(r.exit_code == 0);
  r = runMeasured({tool, "png", "-o", "below.tif", "--src-crs", "EPSG:3857", "--max-pixels", formatDouble(area - 1)});
  CHECK(r.exit_code == 1);
  CHECK_THAT(r.err, Catch::Contains("is more than --max-pixels " + formatDouble(area - 1)));
}

TEST_CASE("tiles in Germany and Georgia reprojected onto one grid are refused from their headers, in little memory",
          "[stitch][limits]") {
  // The case: a 0.15 m tile near Munich (UTM 32N) and one near Tbilisi (UTM 38N) with
  // --dst-crs EPSG:3857 would make a grid of ~1e13 px. It is refused by --max-pixels after the
  // warp suggestions (headers only), before anything is decoded or allocated.
  fs::create_directories("far");
  const std::vector<std::uint8_t> px(256 * 256 * 3, 90);
  for (const auto& [name, epsg, e, n] : std::vector<std::tuple<std::string, int, double, double>>{
           {"munich.tif", 32632, 690000.0, 5334000.0}, {"tbilisi.tif", 32638, 485000.0, 4620000.0}}) {
    GeoTiffWriter w(fs::path("far") / name, 256, 256, 3, GeoTransform::northUp(e, n, 0.15, 0.15), Crs::fromEpsg(epsg),
                    {}, false, "t");
    w.writeRows(0, 256, px.data());
    w.close();
  }
  const auto r =
      runMeasured({(test::toolsDir() / "cvml-stitch").string(), "far", "-o", "far.tif", "--dst-crs", "EPSG:3857"});
  INFO(r.err);
  CHECK(r.exit_code == 1);
  CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  CHECK_THAT(r.err,
             Catch::StartsWith("cvml-stitch: stitch: output grid of ") &&
                 Catch::Contains(
                     "gigapixels) is more than --max-pixels 4000000000: check the tiles' georeference, --dst-crs"));
  CHECK(r.peak_mb < 100);
  CHECK_FALSE(fs::exists("far.tif"));
}

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

TEST_CASE("tiles whose world files carry GDAL's 10 decimals are on the grid however far apart", "[stitch]") {
  // Zoom-20 Web Mercator pixels: 0.14929107086948487 m, written 0.1492910709 (GDAL's %.10f).
  // Tiles placed with the true size drift from the rounded one by 2e-10 px per px: 1.4e-6 px at
  // 7000 px. Such a tile is still on the grid -- copied byte for byte -- and the mosaic's last
  // column and row are the tiles' own (they were holes when it was shifted by 1.4e-6 px).
  const double res = 0.14929107086948487, x0 = -140519.39122612402, y0 = 6756479.373820094;
  fs::create_directories("wf");
  Pcg32 rng(7);
  std::vector<cv::Mat> tiles;
  // A row of tiles 7000 px apart, and one 7000 px below the first: a 7064 x 7064 grid, mostly empty.
  const std::vector<std::pair<int, int>> at = {{0, 0}, {7000, 0}, {0, 7000}};
  for (std::size_t k = 0; k < at.size(); ++k) {
    cv::Mat t(64, 64, CV_8UC3);
    for (int y = 0; y < 64; ++y)
      for (int x = 0; x < 64; ++x)
        for (int c = 0; c < 3; ++c) t.at<cv::Vec3b>(y, x)[c] = static_cast<std::uint8_t>(rng.uniformInt(256));
    const std::string name = "wf/t" + std::to_string(k);
    REQUIRE(cv::imwrite(name + ".png", t));
    char wld[256];
    std::snprintf(wld, sizeof wld, "%.10f\n0.0000000000\n0.0000000000\n%.10f\n%.10f\n%.10f\n", res, -res,
                  x0 + at[k].first * res + res / 2, y0 - at[k].second * res - res / 2);
    std::ofstream(name + ".pgw") << wld;
    cv::Mat rgb;
    cv::cvtColor(t, rgb, cv::COLOR_BGR2RGB);
    tiles.push_back(rgb);
  }
  StitchOptions o;
  o.input = "wf";
  o.output = "wf.tif";
  o.src_crs = "EPSG:3857";
  const auto rep = stitch(o);
  for (const auto& in : rep["inputs"]) CHECK(in["placement"] == "copy");
  const Image im = load("wf.tif");
  REQUIRE(im.w == 7064);
  REQUIRE(im.h == 7064);
  for (std::size_t k = 0; k < at.size(); ++k) {
    std::size_t differ = 0, holes = 0;
    for (int y = 0; y < 64; ++y)
      for (int x = 0; x < 64; ++x) {
        const std::size_t q = static_cast<std::size_t>(at[k].second + y) * im.w + at[k].first + x;
        holes += im.mask[q] == 0;
        for (int c = 0; c < 3; ++c) differ += im.rgb[3 * q + c] != tiles[k].ptr<std::uint8_t>(y)[3 * x + c];
      }
    INFO("tile " << k);
    CHECK(holes == 0);
    CHECK(differ == 0);
  }
}
