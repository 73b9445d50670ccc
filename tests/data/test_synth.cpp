// cvml-synth: determinism, truth consistency, and the datasets' own formats.
#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>

#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "cvml/data/robotcar.hpp"
#include "cvml/data/vigor.hpp"
#include "cvml/geo/utm.hpp"
#include "cvml/synth/dataset.hpp"
#include "cvml/synth/render.hpp"
#include "cvml/synth/world.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml;
using namespace cvml::synth;

namespace {
cv::Mat readRgb(const fs::path& p) {
  cv::Mat bgr = cv::imread(p.string(), cv::IMREAD_COLOR);
  REQUIRE_FALSE(bgr.empty());
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  return rgb;
}

struct TruthRow {
  std::string file, crs;
  int width, height;
  std::array<double, 6> gt;
  double shift_x, shift_y;
  int logo_px;
};

std::vector<TruthRow> readTruth(const fs::path& csv) {
  std::vector<TruthRow> rows;
  const auto lines = readLines(csv, "test");
  REQUIRE(lines.at(0) == "file,crs,width,height,gt0,gt1,gt2,gt3,gt4,gt5,shift_x_px,shift_y_px,logo_px");
  for (std::size_t i = 1; i < lines.size(); ++i) {
    const auto f = split(lines[i], ',');
    REQUIRE(f.size() == 13);
    TruthRow r;
    r.file = std::string(f[0]);
    r.crs = std::string(f[1]);
    r.width = static_cast<int>(parseInt(f[2], "t", "w"));
    r.height = static_cast<int>(parseInt(f[3], "t", "h"));
    for (int k = 0; k < 6; ++k) r.gt[k] = parseDouble(f[4 + k], "t", "gt");
    r.shift_x = parseDouble(f[10], "t", "sx");
    r.shift_y = parseDouble(f[11], "t", "sy");
    r.logo_px = static_cast<int>(parseInt(f[12], "t", "logo"));
    rows.push_back(r);
  }
  return rows;
}

// wpx_from_pixel of an EPSG:3857 tile from its geotransform.
geo::Affine2 wpxFromPixelOf3857(const std::array<double, 6>& gt) {
  const double res = geo::mercatorMetresPerPixel(kWorldZoom, 1.0);
  const geo::Affine2 wpx_from_merc(1.0 / res, 0, geo::kWebMercatorHalfExtentM / res, 0, -1.0 / res,
                                   geo::kWebMercatorHalfExtentM / res);
  return wpx_from_merc * geo::Affine2::fromGdal(gt);
}

SynthOptions smallOptions() {
  SynthOptions o;  // what synthSmall() ran: defaults, seed 1
  o.seed = 1;
  return o;
}
}  // namespace

TEST_CASE("same seed gives a byte-identical tree whatever the threads, another seed differs", "[synth]") {
  const fs::path cached = test::synthSmall();  // made with --threads 2
  SynthOptions o = smallOptions();
  o.output = "again";
  o.threads = 1;
  writeSynthDataset(o);
  // manifest.json lists every file's sha256: equal reports (timings aside), equal trees.
  CHECK(test::reproducibleReport("again/manifest.json") == test::reproducibleReport(cached / "manifest.json"));
  WorldOptions w1, w2;
  w2.seed = 2;
  CHECK(World::generate(w1).toJson() != World::generate(w2).toJson());
  CHECK(World::generate(w1).toJson() == World::generate(w1).toJson());
}

TEST_CASE("every tile equals the world rendered at its truth geotransform", "[synth]") {
  const fs::path root = test::synthSmall();
  const World world = World::generate(mainWorldOptions(smallOptions()));
  const SatelliteRenderer sat(world, Appearance::forTime(0));
  for (const char* scheme : {"utm-en", "static", "xyz"}) {
    INFO(scheme);
    const auto rows = readTruth(root / "tiles" / scheme / "truth.csv");
    REQUIRE(rows.size() > 8);
    for (std::size_t i = 0; i < rows.size(); i += rows.size() / 5) {
      const TruthRow& r = rows[i];
      const cv::Mat tile = readRgb(root / "tiles" / scheme / r.file);
      REQUIRE(tile.cols == r.width);
      cv::Mat expect = sat.render(wpxFromPixelOf3857(r.gt), r.width, r.height);
      cv::Rect content(0, 0, r.width, r.height - r.logo_px);
      CHECK(cv::norm(tile(content), expect(content), cv::NORM_INF) == 0);
    }
  }
  // xyz tiles are on the world raster's own grid: exact crops of world/satellite.tif.
  const cv::Mat full = readRgb(root / "world/satellite.tif");
  const auto xyz = readTruth(root / "tiles/xyz/truth.csv");
  for (std::size_t i = 0; i < xyz.size(); i += 17) {
    const geo::Vec2 origin = wpxFromPixelOf3857(xyz[i].gt).apply({0, 0});
    const int x = static_cast<int>(std::lround(origin.x - world.lo().x)),
              y = static_cast<int>(std::lround(origin.y - world.lo().y));
    const cv::Mat tile = readRgb(root / "tiles/xyz" / xyz[i].file);
    CHECK(cv::norm(tile, full(cv::Rect(x, y, 256, 256)), cv::NORM_INF) == 0);
  }
}

TEST_CASE("misregistered tiles: content shifted by the recorded offset from the name", "[synth]") {
  SynthOptions o = smallOptions();
  o.output = "mis";
  o.parts = {"tiles"};
  o.schemes = {"utm-en"};
  o.misregister_px = 3;
  o.threads = 2;
  writeSynthDataset(o);
  const World world = World::generate(mainWorldOptions(o));
  const SatelliteRenderer sat(world, Appearance::forTime(0));
  const auto rows = readTruth("mis/tiles/utm-en/truth.csv");
  double sum2 = 0;
  for (const auto& r : rows) sum2 += r.shift_x * r.shift_x + r.shift_y * r.shift_y;
  CHECK(std::sqrt(sum2 / (2 * rows.size())) == Approx(3).epsilon(0.35));
  for (std::size_t i = 0; i < rows.size(); i += 9) {
    const TruthRow& r = rows[i];
    // Nominal position from the name: the tile centre is the UTM point <E>_<N>.
    const std::string stem = r.file.substr(0, r.file.size() - 4);
    const auto en = split(stem, '_');
    const geo::LatLon ll =
        geo::wgs84FromUtm(geo::parseUtmZone("30U"), parseDouble(en[0], "t", "e"), parseDouble(en[1], "t", "n"));
    const geo::Vec2 nominal_origin = wpxFromWgs84(ll) - geo::Vec2{300, 300};
    const geo::Vec2 true_origin = wpxFromPixelOf3857(r.gt).apply({0, 0});
    CHECK(true_origin.x - nominal_origin.x == Approx(r.shift_x).margin(1e-6));
    CHECK(true_origin.y - nominal_origin.y == Approx(r.shift_y).margin(1e-6));
    const cv::Mat tile = readRgb(fs::path("mis/tiles/utm-en") / r.file);
    CHECK(cv::norm(tile, sat.render(wpxFromPixelOf3857(r.gt), 600, 600), cv::NORM_INF) == 0);
  }
}

TEST_CASE("a building's centroid pixel has its roof colour", "[synth]") {
  const fs::path root = test::synthSmall();
  const World world = World::generate(mainWorldOptions(smallOptions()));
  const cv::Mat full = readRgb(root / "world/satellite.tif");
  int checked = 0, matched = 0;
  for (std::size_t b = 0; b < world.buildings().size(); ++b) {
    const Building& bd = world.buildings()[b];
    const TopSample s = world.topAt(bd.centroid);
    if (s.building != static_cast<int>(b)) continue;  // centroid of an L outside it, or under a tree
    const int x = static_cast<int>(std::floor(bd.centroid.x - world.lo().x));
    const int y = static_cast<int>(std::floor(bd.centroid.y - world.lo().y));
    if (x < 0 || y < 0 || x >= full.cols || y >= full.rows) continue;
    const cv::Vec3b px = full.at<cv::Vec3b>(y, x);
    ++checked;
    // Roof colour up to texture noise (+-12 %), or the same in a neighbour's shadow.
    const auto near = [&](double k) {
      return std::abs(px[0] - bd.roof.r * k) <= 0.14 * bd.roof.r * k + 3 &&
             std::abs(px[1] - bd.roof.g * k) <= 0.14 * bd.roof.g * k + 3 &&
             std::abs(px[2] - bd.roof.b * k * (k < 1 ? 1.08 : 1)) <= 0.14 * bd.roof.b * k + 4;
    };
    matched += near(1.0) || near(0.55);
  }
  CHECK(checked > 50);
  CHECK(matched == checked);
}

TEST_CASE("a tall isolated building appears at its true bearing and angular height", "[synth]") {
  const geo::LatLon anchor{51.7566, -1.2599};
  const geo::Vec2 c = wpxFromWgs84(anchor);
  const double mpw = geo::groundResolution(anchor.lat_deg, kWorldZoom, 1.0), m = 1.0 / mpw;
  // A 2 m x 2 m, 40 m tower 80 m from the camera at compass bearing 37 deg.
  const double bearing = 37.0 * geo::kDegToRad, dist = 80.0, height = 40.0;
  const geo::Vec2 tower = c + (dist * m) * geo::Vec2{std::sin(bearing), -std::cos(bearing)};
  Building b;
  ConvexPolygon fp;
  fp.pts = {tower + geo::Vec2{-m, -m}, tower + geo::Vec2{m, -m}, tower + geo::Vec2{m, m}, tower + geo::Vec2{-m, m}};
  b.parts = {fp};
  b.height_m = height;
  b.roof = {200, 0, 0};
  b.wall = {250, 20, 20};
  const World world(anchor, c - geo::Vec2{2000, 2000}, c + geo::Vec2{2000, 2000}, {}, {b}, {});
  Appearance flat;
  flat.noise = 0;
  const GroundRenderer ground(world, flat);
  PanoramaCamera cam;
  cam.position_wpx = c;
  cam.height_m = 2.0;
  cam.width = 2048;
  cam.height = 1024;
  const cv::Mat pano = ground.renderPanorama(cam);
  // Columns and rows where the tower's red shows.
  double col_sum = 0;
  int cols = 0, top_row = cam.height;
  for (int x = 0; x < pano.cols; ++x) {
    bool hit = false;
    for (int y = 0; y < pano.rows; ++y) {
      const cv::Vec3b p = pano.at<cv::Vec3b>(y, x);
      if (p[0] > 150 && p[1] < 90 && p[2] < 90) {
        hit = true;
        top_row = std::min(top_row, y);
      }
    }
    if (hit) {
      col_sum += x;
      ++cols;
    }
  }
  REQUIRE(cols > 0);
  const double expect_col = (37.0 + 180.0) / 360.0 * cam.width - 0.5;
  CHECK(std::abs(col_sum / cols - expect_col) <= 1.0);
  // Top edge: elevation atan((40 - 2) / distance to the nearest face, ~79 m).
  const double elev = std::atan2(height - 2.0, dist - 1.0);
  const double expect_row = (0.5 - elev / geo::kPi) * cam.height;
  CHECK(std::abs(top_row - expect_row) <= 1.5);
}

TEST_CASE("the VIGOR tree parses with the real files' rules", "[synth]") {
  const fs::path root = test::synthSmall() / "vigor";
  for (const auto& city : data::vigorCities()) {
    INFO(city.name);
    const auto sats = data::readVigorSatelliteList(root / "splits" / city.name / "satellite_list.txt");
    const std::set<std::string> sat_set(sats.begin(), sats.end());
    const auto lines = data::readVigorSplitFile(root / "splits" / city.name / "pano_label_balanced.txt");
    REQUIRE(lines.size() >= 20);
    const double limit = data::vigorPositiveLimitPx(city.metres_per_pixel);
    for (const auto& l : lines) {
      REQUIRE(fs::exists(root / city.name / "panorama" / l.panorama));
      const auto pano = data::parseVigorPanoName(l.panorama);
      REQUIRE(pano);
      CHECK(std::max(std::abs(l.pairs[0].r), std::abs(l.pairs[0].c)) <= limit);
      for (const auto& p : l.pairs) {
        REQUIRE(sat_set.count(p.satellite));
        REQUIRE(fs::exists(root / city.name / "satellite" / p.satellite));
        const auto implied =
            data::offsetFromNames(pano->position, *data::parseVigorSatelliteName(p.satellite), city.metres_per_pixel);
        CHECK(std::hypot(implied.r - p.r, implied.c - p.c) <= 1.0);
      }
    }
    const cv::Mat img = cv::imread((root / city.name / "panorama" / lines[0].panorama).string());
    CHECK(img.cols == 2 * img.rows);
  }
}

TEST_CASE("the RobotCar tree parses like the real lists, yaw follows the direction of travel", "[synth]") {
  const fs::path root = test::synthSmall() / "robotcar";
  const auto yaw_train = data::readNpy1D(root / "train_yaw.npy");
  CHECK(data::readRobotCarList(root / "training.txt").size() == yaw_train.size());
  CHECK(data::readRobotCarList(root / "validation.txt").size() == data::readNpy1D(root / "val_yaw.npy").size());
  std::vector<data::RobotCarEntry> test;
  for (const char* f : {"test1_j.txt", "test2_j.txt", "test3_j.txt"}) {
    const auto l = data::readRobotCarList(root / f);
    test.insert(test.end(), l.begin(), l.end());
  }
  const auto yaw = data::readNpy1D(root / "test_yaw.npy");
  REQUIRE(test.size() == yaw.size());
  const auto lookup = data::readRobotCarLookup(root / "lookup_test.txt");
  REQUIRE(lookup.size() == test.size());
  std::map<std::string, std::int64_t> t_of;
  for (const auto& l : lookup) t_of[l.ground] = l.timestamp_us;
  std::vector<std::size_t> order(test.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(),
            [&](auto a, auto b) { return t_of.at(test[a].ground) < t_of.at(test[b].ground); });
  std::vector<double> err;
  for (std::size_t k = 0; k + 1 < order.size(); ++k) {
    const auto& a = test[order[k]];
    const auto& b = test[order[k + 1]];
    if (a.traversal != b.traversal) continue;
    REQUIRE(fs::exists(root / a.ground));
    const double de = b.easting_m - a.easting_m, dn = b.northing_m - a.northing_m;
    const double grid_bearing = std::atan2(de, dn);
    // Travel direction (grid) + convergence = true bearing = compass(yaw).
    double gamma = 0;
    geo::wgs84FromUtm(geo::parseUtmZone("30U"), a.easting_m, a.northing_m, &gamma);
    const double diff = std::remainder(
        data::compassFromRobotCarYaw(yaw[order[k]]) - grid_bearing - gamma * geo::kDegToRad, 2 * geo::kPi);
    err.push_back(std::abs(diff) * geo::kRadToDeg);
  }
  REQUIRE(err.size() > 100);
  std::sort(err.begin(), err.end());
  CHECK(err[err.size() / 2] <= 2.0);
}

TEST_CASE("cvml-synth --vigor-panoramas and --vigor-area: a learning-sized city with the same rules", "[synth]") {
  const std::string tool = (test::toolsDir() / "cvml-synth").string();
  const auto r = test::runCommand(tool +
                                  " -o learn --parts vigor --vigor-cities Seattle --vigor-panoramas 300 "
                                  "--vigor-area 300 --panorama-width 64 --point-sampling --threads 2 --quiet");
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  const data::VigorCity& city = *data::findVigorCity("Seattle");
  const auto lines = data::readVigorSplitFile("learn/vigor/splits/Seattle/pano_label_balanced.txt");
  CHECK(lines.size() == 300);
  const auto sats = data::readVigorSatelliteList("learn/vigor/splits/Seattle/satellite_list.txt");
  // 300 m square, images every 36.48 m (the grid of 640 px at 0.114 m/px): at most 8 x 8 images.
  CHECK(sats.size() <= 64);
  CHECK(lines.size() > 4 * sats.size());  // several panoramas per satellite image
  std::set<std::string> names;
  const double limit = data::vigorPositiveLimitPx(city.metres_per_pixel);
  for (const auto& l : lines) {
    names.insert(l.panorama);
    CHECK(std::max(std::abs(l.pairs[0].r), std::abs(l.pairs[0].c)) <= limit);
    const auto pano = data::parseVigorPanoName(l.panorama);
    REQUIRE(pano);
    for (const auto& p : l.pairs) {
      const auto implied =
          data::offsetFromNames(pano->position, *data::parseVigorSatelliteName(p.satellite), city.metres_per_pixel);
      CHECK(std::hypot(implied.r - p.r, implied.c - p.c) <= 1.0);
    }
  }
  CHECK(names.size() == 300);
  CHECK(readLines("learn/vigor/splits/Seattle/same_area_balanced_train.txt", "test").size() == 150);
  const cv::Mat img = cv::imread(("learn/vigor/Seattle/panorama/" + lines[0].panorama));
  CHECK(img.cols == 64);
  // Areas outside the supported range are refused.
  const auto bad = test::runCommand(tool + " -o x --parts vigor --vigor-area 100 --quiet");
  CHECK(bad.exit_code == 1);
  CHECK_THAT(bad.err, Catch::Contains("--vigor-area must be in [150, 20000] m"));
}

TEST_CASE("synthetic RobotCar poses stay far enough inside the world for every cvml-sample mode, whatever the seed",
          "[synth][robotcar]") {
  // Seed 11 once put a training pose within a train-mode patch (800 px turned, plus up to 283 px
  // of offset) of the world's edge, and cvml-sample's default --edge error refused it. Every split
  // in every mode (each patch cut, only the manifest written) must pass with the default policy.
  for (const char* seed : {"11", "23"}) {
    const std::string dir = std::string("s") + seed;
    const auto synth = test::runCommand((test::toolsDir() / "cvml-synth").string() + " -o " + dir +
                                        " --size small --parts world,robotcar --quiet --seed " + seed);
    INFO(synth.err);
    REQUIRE(synth.exit_code == 0);
    for (const char* mode : {"train", "test", "orientations"}) {
      const auto r = test::runCommand((test::toolsDir() / "cvml-sample").string() + " --split robotcar --root " + dir +
                                      "/robotcar --map " + dir + "/world/satellite.tif --splits training validation " +
                                      "test1 test2 test3 --dry-run --quiet --mode " + mode + " -o " + dir + "_" + mode);
      INFO("seed " << seed << ", mode " << mode << ": " << r.err);
      CHECK(r.exit_code == 0);
    }
    fs::remove_all(dir);
  }
}
