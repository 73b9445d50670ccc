// cvml-sample's sampler: exact camera pixels, heading alignment, interpolation accuracy,
// orientation classes, real RobotCar poses, determinism and bad input.
#include <GeographicLib/Geodesic.hpp>
#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "cvml/common/error.hpp"
#include "cvml/common/prng.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "cvml/data/poses.hpp"
#include "cvml/data/robotcar.hpp"
#include "cvml/data/sample_job.hpp"
#include "cvml/data/sampler.hpp"
#include "cvml/geo/control_points.hpp"
#include "cvml/geo/raster.hpp"
#include "cvml/geo/utm.hpp"
#include "cvml/synth/world.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml;
using namespace cvml::data;

namespace {
constexpr double kPi = 3.14159265358979323846;

// An (almost empty) sparse GeoTIFF: geometry only, for pose -> map tests.
void sparseMap(const fs::path& p, int w, int h, const geo::GeoTransform& gt, int epsg) {
  geo::GeoTiffOptions o;
  o.creation_options = {"SPARSE_OK=TRUE"};
  geo::GeoTiffWriter wr(p, w, h, 3, gt, geo::Crs::fromEpsg(epsg), o, false, "test");
  wr.close();
}

struct Row {
  std::map<std::string, std::string> f;
  double d(const std::string& k) const { return parseDouble(f.at(k), "t", k); }
};
std::vector<Row> readManifest(const fs::path& p) {
  const auto lines = readLines(p, "t");
  REQUIRE(lines.at(0) == kManifestHeader);
  const auto head = split(lines[0], ',');
  std::vector<Row> rows;
  for (std::size_t i = 1; i < lines.size(); ++i) {
    const auto v = split(lines[i], ',');
    REQUIRE(v.size() == head.size());
    Row r;
    for (std::size_t k = 0; k < v.size(); ++k) r.f[std::string(head[k])] = std::string(v[k]);
    rows.push_back(r);
  }
  return rows;
}

geo::Vec2 apply(const Row& r, geo::Vec2 map) {
  return {r.d("m00") * map.x + r.d("m01") * map.y + r.d("m02"), r.d("m10") * map.x + r.d("m11") * map.y + r.d("m12")};
}
}  // namespace

TEST_CASE("1000 random poses: camera pixel exact, a marker 20 m ahead straight above", "[sampler]") {
  const fs::path root = test::synthSmall();
  const fs::path map = root / "world/satellite.tif";
  const auto world_json = nlohmann::json::parse(readFile(root / "world/world.json", "t"));
  const geo::Vec2 lo{world_json["bounds_wpx"][0].get<double>(), world_json["bounds_wpx"][1].get<double>()};
  // Random poses in UTM 30U inside the world, random headings.
  Pcg32 rng(5, 5);
  const geo::UtmZone zone = geo::parseUtmZone("30U");
  std::vector<Pose> poses;
  std::vector<geo::LatLon> truth;
  for (int i = 0; i < 1000; ++i) {
    const geo::Vec2 wpx = lo + geo::Vec2{rng.uniform(600, 3300), rng.uniform(600, 3300)};
    const geo::LatLon ll = synth::wgs84FromWpx(wpx);
    const auto u = geo::utmFromWgs84(ll, zone);
    Pose p;
    p.x = u.easting_m;
    p.y = u.northing_m;
    p.heading_deg = rng.uniform(0, 360);
    p.ground = "p" + std::to_string(i);
    p.source = "random";
    p.line = i + 1;
    poses.push_back(p);
    truth.push_back(ll);
  }
  SampleJob job;
  job.poses = poses;
  job.map = map;
  job.output_dir = "out";
  job.write_images = false;
  job.sampler.edge = EdgePolicy::kPad;
  job.threads = 2;
  runSampleJob(job);
  const auto rows = readManifest("out/manifest.csv");
  REQUIRE(rows.size() == 1000);
  const auto& g = GeographicLib::Geodesic::WGS84();
  double worst_px = 0, worst_deg = 0;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    // The world point under the camera, through GeographicLib and the world's own frame (not the
    // sampler's PROJ path), into map pixels, then through the manifest's affine.
    const geo::Vec2 cam_map = synth::wpxFromWgs84(truth[i]) - lo;
    const geo::Vec2 cam_patch = apply(rows[i], cam_map);
    worst_px = std::max(worst_px, std::hypot(cam_patch.x - rows[i].d("cam_x"), cam_patch.y - rows[i].d("cam_y")));
    double lat2 = 0, lon2 = 0;
    g.Direct(truth[i].lat_deg, truth[i].lon_deg, poses[i].heading_deg, 20.0, lat2, lon2);
    const geo::Vec2 marker = apply(rows[i], synth::wpxFromWgs84({lat2, lon2}) - lo);
    const double ang = std::atan2(marker.x - cam_patch.x, -(marker.y - cam_patch.y)) * 180 / kPi;
    worst_deg = std::max(worst_deg, std::abs(ang));
    // 20 m at ~0.0924 m/px.
    CHECK(std::hypot(marker.x - cam_patch.x, marker.y - cam_patch.y) * rows[i].d("mpp") == Approx(20.0).epsilon(1e-3));
  }
  CHECK(worst_px <= 0.5);
  CHECK(worst_deg <= 0.1);
}

TEST_CASE("an analytic pattern is reproduced within the interpolation bound", "[sampler]") {
  // f(x, y) = 128 + 100 sin(2 pi x / 47) cos(2 pi y / 61) over map pixel centres, EPSG:3857.
  const int W = 2400, H = 2400;
  const auto f = [](double x, double y) { return 128 + 100 * std::sin(2 * kPi * x / 47) * std::cos(2 * kPi * y / 61); };
  {
    const geo::Vec2 origin = geo::mercatorFromWgs84({51.75, -1.26});
    const double res = geo::mercatorMetresPerPixel(20);
    geo::GeoTiffWriter wr("f.tif", W, H, 3, geo::GeoTransform::northUp(origin.x, origin.y, res, res),
                          geo::Crs::fromEpsg(3857), {}, false, "test");
    std::vector<std::uint8_t> row(static_cast<std::size_t>(W) * 3);
    for (int y = 0; y < H; ++y) {
      for (int x = 0; x < W; ++x)
        row[3 * x] = row[3 * x + 1] = row[3 * x + 2] = static_cast<std::uint8_t>(std::lround(f(x + 0.5, y + 0.5)));
      wr.writeRows(y, 1, row.data());
    }
    wr.close();
  }
  const geo::RasterReader map("f.tif", "test");
  // Bilinear error <= (|f_xx| + |f_yy|)/8 + 0.5 (map quantisation) + 0.5 (output rounding); the
  // area prefilter (512 from 800) adds at most k^2/24 * (|f_xx| + |f_yy|).
  const double fxx = 100 * std::pow(2 * kPi / 47, 2), fyy = 100 * std::pow(2 * kPi / 61, 2);
  for (int out : {800, 512}) {
    SamplerOptions so;
    so.patch_size = out;
    so.mode = SampleMode::kTest;
    PatchSampler s(map, geo::Crs::fromEpsg(3857), so);
    const double k = 800.0 / out;
    const double bound = (fxx + fyy) / 8 + 1.0 + (out < 800 ? k * k / 24 * (fxx + fyy) + (fxx + fyy) / 8 : 0);
    std::vector<std::uint8_t> rgb(static_cast<std::size_t>(out) * out * 3);
    for (double heading : {0.0, 33.0, 90.0, 211.0}) {
      PatchSampler::MapPose mp{{1200.3, 1170.8}, heading, 0.0924};
      const PatchGeometry g = s.geometries(mp, 0).at(0);
      REQUIRE(s.warp(g, rgb.data()) == 0);
      const geo::Affine2 inv = g.patch_from_map.inverse();
      double worst = 0;
      for (int r = 0; r < out; r += 3)
        for (int c = 0; c < out; c += 3) {
          const geo::Vec2 m = inv.apply({c + 0.5, r + 0.5});
          worst = std::max(worst, std::abs(rgb[3 * (static_cast<std::size_t>(r) * out + c)] - f(m.x, m.y)));
        }
      INFO("out " << out << " heading " << heading << " bound " << bound);
      CHECK(worst <= bound);
    }
  }
}

TEST_CASE("orientation mode: the true heading's class is the closest rotation", "[sampler]") {
  const geo::RasterReader map(test::synthSmall() / "world/satellite.tif", "test");
  SamplerOptions aligned_o;
  aligned_o.max_offset_px = 0;  // centred on the camera, like the orientation patches
  aligned_o.patch_size = 200;
  SamplerOptions orient_o = aligned_o;
  orient_o.mode = SampleMode::kOrientations;
  PatchSampler aligned(map, geo::Crs::fromEpsg(3857), aligned_o), orient(map, geo::Crs::fromEpsg(3857), orient_o);
  Pcg32 rng(11, 2);
  const std::size_t n = static_cast<std::size_t>(200) * 200 * 3;
  std::vector<std::uint8_t> a(n), b(n);
  for (int i = 0; i < 40; ++i) {
    PatchSampler::MapPose mp{{rng.uniform(900, 2900), rng.uniform(900, 2900)}, rng.uniform(0, 360), 0.0924};
    aligned.warp(aligned.geometries(mp, 0).at(0), a.data());
    const auto gs = orient.geometries(mp, 0);
    REQUIRE(gs.size() == 16);
    int best = -1;
    double best_d = 1e300;
    for (const auto& g : gs) {
      orient.warp(g, b.data());
      double d = 0;
      for (std::size_t k = 0; k < n; ++k) d += (a[k] - b[k]) * (a[k] - b[k]);
      if (d < best_d) {
        best_d = d;
        best = g.orientation;
      }
    }
    INFO("heading " << mp.heading_deg);
    CHECK(best == gs[0].heading_class);
  }
}

TEST_CASE("real RobotCar poses: inside the seed's map, travel points up, convergence helps", "[sampler][real]") {
  // The seed's map frame: its five control points fitted as an affine UTM -> map pixel.
  const std::vector<geo::ControlPoint> gcps = {{{619400, 5736195}, {900, 900}},
                                               {{619400, 5734600}, {492, 18168}},
                                               {{620795, 5736195}, {15966, 1260}},
                                               {{620795, 5734600}, {15553, 18528}},
                                               {{620100, 5735400}, {8255, 9688}}};
  const geo::Affine2 pixel_from_utm = geo::fitAffine(gcps).to_from_from;
  fs::path dir = test::dataDir() / "oxford_split";
  std::vector<Pose> all;
  if (test::haveSharedData()) {
    dir = test::sharedDataDir() / "oxford_split";
    for (const char* s : {"training", "validation", "test1", "test2", "test3"}) {
      const auto p = readRobotCarSplitPoses(dir, s);
      all.insert(all.end(), p.begin(), p.end());
    }
    CHECK(all.size() == 17067 + 1698 + 5089);
  }
  for (const Pose& p : all) {
    const geo::Vec2 px = pixel_from_utm.apply({p.x, p.y});
    REQUIRE(px.x >= 0);
    REQUIRE(px.y >= 0);
    REQUIRE(px.x < 20000);
    REQUIRE(px.y < 17000);
  }
  // The seed's map as a raster: north-up Web Mercator, zoom 20, through the fitted frame (geometry only).
  const geo::Affine2 utm_from_pixel = pixel_from_utm.inverse();
  const geo::Vec2 centre_utm = utm_from_pixel.apply({10000, 8500});
  const geo::LatLon c = geo::wgs84FromUtm(geo::parseUtmZone("30U"), centre_utm.x, centre_utm.y);
  const geo::Vec2 cm = geo::mercatorFromWgs84(c);
  const double res = geo::mercatorMetresPerPixel(20);
  sparseMap("seed3857.tif", 20000, 17000, geo::GeoTransform::northUp(cm.x - 10000 * res, cm.y + 8500 * res, res, res),
            3857);
  // And the same area as a UTM-gridded map, where the convergence must be applied explicitly.
  sparseMap("seed32630.tif", 20000, 17000, geo::GeoTransform::northUp(619000, 5736700, 0.1, 0.1), 32630);
  // test1_j (or its 300-line excerpt), in time order.
  std::vector<Pose> t1 = test::haveSharedData()
                             ? readRobotCarSplitPoses(dir, "test1")
                             : readRobotCarPoses(dir / "test1_j_head300.txt", dir / "test1_yaw_head300.npy");
  const auto lookup =
      readRobotCarLookup(test::haveSharedData() ? dir / "lookup_test.txt" : dir / "lookup_test1_head300.txt");
  std::map<std::string, std::int64_t> t_of;
  for (const auto& l : lookup) t_of[l.ground] = l.timestamp_us;
  std::sort(t1.begin(), t1.end(), [&](const Pose& a, const Pose& b) { return t_of.at(a.ground) < t_of.at(b.ground); });
  for (const char* mapname : {"seed3857.tif", "seed32630.tif"}) {
    INFO(mapname);
    const geo::RasterReader map(mapname, "test");
    SamplerOptions so;
    so.mode = SampleMode::kTest;
    PatchSampler s(map, geo::Crs::fromEpsg(32630), so);
    std::vector<double> err, err_no_conv;
    for (std::size_t i = 0; i + 1 < t1.size(); ++i) {
      const double step = std::hypot(t1[i + 1].x - t1[i].x, t1[i + 1].y - t1[i].y);
      if (step < 1 || step > 10) continue;
      const auto mp = s.toMap(t1[i]);
      const auto mq = s.toMap(t1[i + 1]);
      const PatchGeometry g = s.geometries(mp, i).at(0);
      const geo::Vec2 d = g.patch_from_map.applyLinear(mq.px - mp.px);
      err.push_back(std::abs(std::atan2(d.x, -d.y)) * 180 / kPi);
      // Ignoring the convergence: take the true-north heading as a grid heading.
      Pose grid = t1[i];
      double gamma = 0;
      geo::wgs84FromUtm(geo::parseUtmZone("30U"), grid.x, grid.y, &gamma);
      grid.heading_deg += gamma;  // what a grid-north heading of the same number turns into
      const auto mg = s.toMap(grid);
      const geo::Vec2 dg = s.geometries(mg, i).at(0).patch_from_map.applyLinear(mq.px - mp.px);
      err_no_conv.push_back(std::abs(std::atan2(dg.x, -dg.y)) * 180 / kPi);
    }
    // The full test1_j (../shared) has ~1600 usable steps, the committed 300-line excerpt ~50.
    REQUIRE(err.size() > (test::haveSharedData() ? 200u : 40u));
    std::sort(err.begin(), err.end());
    std::sort(err_no_conv.begin(), err_no_conv.end());
    const double med = err[err.size() / 2], med_no = err_no_conv[err_no_conv.size() / 2];
    INFO("median with convergence " << med << ", without " << med_no);
    CHECK(med <= 2.0);
    CHECK(med < med_no - 0.3);
  }
}
