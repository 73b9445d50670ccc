#include "cvml/synth/dataset.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/hash.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/common/prng.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/report.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "cvml/data/robotcar.hpp"
#include "cvml/data/sampler.hpp"
#include "cvml/data/vigor.hpp"
#include "cvml/geo/crs.hpp"
#include "cvml/geo/raster.hpp"
#include "cvml/geo/utm.hpp"
#include "cvml/synth/render.hpp"
#include "cvml/synth/world.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace cvml::synth {

namespace {

struct Preset {
  double world_w_m, world_h_m;
  double utm_step_m;
  int static_stride_px;
  int traversals;
  double route_m;
  int pin_w, pin_h;
  double hfov_deg;
  double vigor_area_m;
  int panos_per_city;
  int pano_w;
};

Preset presetFor(SynthSize size) {
  switch (size) {
    case SynthSize::kSmall:
      return {360, 360, 40, 560, 6, 320, 384, 288, 80, 200, 24, 1024};
    case SynthSize::kMedium:
      return {1000, 1000, 20, 560, 6, 1500, 512, 384, 80, 400, 150, 2048};
    case SynthSize::kOxford:
      return {0, 0, 40, 560, 6, 3000, 512, 384, 80, 400, 150, 2048};
  }
  throw Error("synth", "unknown --size");
}

// The seed's RobotCar map area (all real poses of ../shared/data lie inside), UTM 30U.
constexpr double kOxfordEmin = 619200, kOxfordEmax = 621000, kOxfordNmin = 5734400, kOxfordNmax = 5736400;

double mercRes() {
  return geo::mercatorMetresPerPixel(kWorldZoom, 1.0);
}
// EPSG:3857 metres of a wpx point.
Vec2 mercOfWpx(Vec2 p) {
  return geo::mercatorFromGlobalPixel(p, kWorldZoom, 1.0);
}

std::array<double, 6> mercGtOfOrigin(Vec2 origin_wpx, double wpx_per_px) {
  const Vec2 m = mercOfWpx(origin_wpx);
  const double r = mercRes() * wpx_per_px;
  return {m.x, r, 0, m.y, 0, -r};
}

std::string fixed(double v, int decimals) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

struct TileJob {
  std::string rel;
  geo::Affine2 wpx_from_pixel;
  int width = 0, height = 0;
  std::string crs;
  std::array<double, 6> gt{};
  Vec2 shift;
  int logo_px = 0;
  bool geotiff = false;
  int epsg = 0;
};

void drawLogo(cv::Mat& img, int rows) {
  // A provider's logo strip: a flat grey bar with a fixed "text" pattern.
  const int y0 = img.rows - rows;
  img(cv::Rect(0, y0, img.cols, rows)).setTo(cv::Scalar(236, 236, 236));
  for (int k = 0; k < 8; ++k) {
    const int x = 8 + k * (rows + 6);
    cv::rectangle(img, cv::Rect(x, y0 + rows / 4, rows * 3 / 4, rows / 2), cv::Scalar(90, 90, 96), cv::FILLED);
  }
}

// Days since 1970-01-01 of a civil date (Howard Hinnant's algorithm): no time zone, no libc.
std::int64_t daysFromCivil(int y, int m, int d) {
  y -= m <= 2;
  const int era = (y >= 0 ? y : y - 399) / 400;
  const int yoe = y - era * 400;
  const int doy = (153 * (m + (m > 2 ? -3 : 9)) + 2) / 5 + d - 1;
  const int doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  return static_cast<std::int64_t>(era) * 146097 + doe - 719468;
}

struct Pose {
  Vec2 wpx;
  double bearing_rad;  // compass: 0 = north, clockwise
  std::int64_t t_us;
  geo::UtmPoint utm;
};

class Writer {
 public:
  Writer(const SynthOptions& o, const fs::path& root, RunReport& report)
      : o_(o), root_(root), report_(report), preset_(presetFor(o.size)) {
    if (o.pinhole_width > 0) preset_.pin_w = o.pinhole_width;
    if (o.pinhole_height > 0) preset_.pin_h = o.pinhole_height;
    if (o.hfov_deg > 0) preset_.hfov_deg = o.hfov_deg;
    if (o.panorama_width > 0) preset_.pano_w = o.panorama_width;
    if (o.vigor_panoramas > 0) preset_.panos_per_city = o.vigor_panoramas;
    if (o.vigor_area_m > 0) {
      preset_.vigor_area_m = o.vigor_area_m;
    } else if (o.vigor_panoramas > 0) {
      // The default density of the medium/oxford presets (150 on 400 x 400 m, about 1 per 1070 m^2,
      // most of it on roads and pavements), kept when more panoramas are asked for.
      preset_.vigor_area_m = std::max(preset_.vigor_area_m, std::sqrt(o.vigor_panoramas * 400.0 * 400.0 / 150.0));
    }
  }

  SynthSummary run() {
    const World world = World::generate(mainWorldOptions(o_));
    log::info("synth: world of {} buildings, {} trees, {} surfaces", world.buildings().size(), world.trees().size(),
              world.surfaces().size());
    const auto want = [&](const char* p) { return std::find(o_.parts.begin(), o_.parts.end(), p) != o_.parts.end(); };
    const SatelliteRenderer sat(world, Appearance::forTime(o_.satellite_time), satelliteSampling(o_));
    report_.phase("world_generated");
    if (want("world")) {
      writeWorld(world, sat);
      report_.phase("world");
    }
    if (want("tiles")) {
      writeTiles(world, sat);
      report_.phase("tiles");
    }
    if (want("robotcar")) {
      writeRobotCar(world);
      report_.phase("robotcar");
    }
    if (want("vigor")) {
      writeVigor();
      report_.phase("vigor");
    }
    return summary_;
  }

 private:
  geo::UtmZone utmZone(const World& w) const {
    // RobotCar's lists are in 30U; elsewhere the anchor's standard zone.
    const geo::UtmZone std_zone = geo::standardUtmZone(w.anchor());
    if (std_zone.zone == 30 && std_zone.north) return geo::parseUtmZone(data::kRobotCarUtmZone);
    return std_zone;
  }

  void mkdirs(const fs::path& rel) { fs::create_directories(root_ / rel); }

  void writeWorld(const World& world, const SatelliteRenderer& sat) {
    mkdirs("world");
    const int w = static_cast<int>(world.hi().x - world.lo().x);
    const int h = static_cast<int>(world.hi().y - world.lo().y);
    const geo::GeoTransform gt = geo::GeoTransform::fromGdal(mercGtOfOrigin(world.lo(), 1.0));
    geo::GeoTiffOptions opts;
    geo::GeoTiffWriter out(root_ / "world/satellite.tif", w, h, 3, gt, geo::Crs::fromEpsg(3857), opts, false, "synth");
    const int band = 512;
    Progress progress("synth world", static_cast<std::uint64_t>((h + band - 1) / band));
    std::vector<std::uint8_t> buf(static_cast<std::size_t>(w) * band * 3);
    for (int y0 = 0; y0 < h; y0 += band) {
      const int rows = std::min(band, h - y0);
      sat.renderInto(geo::Affine2::translation(world.lo().x, world.lo().y + y0), w, rows, buf.data(),
                     static_cast<std::size_t>(w) * 3, o_.threads);
      out.writeRows(y0, rows, buf.data());
      progress.add();
    }
    out.close();
    json j = world.toJson();
    j["satellite"] = {{"file", "satellite.tif"},
                      {"width", w},
                      {"height", h},
                      {"geotransform", gt.toGdal()},
                      {"appearance_time", o_.satellite_time}};
    writeFileAtomic(root_ / "world/world.json", j.dump(1) + "\n", false, "synth");
    summary_.files += 2;
  }

  // The world's corners in UTM: {emin, emax, nmin, nmax}, metres.
  static std::array<double, 4> utmBox(const World& world, const geo::UtmZone& zone) {
    std::array<double, 4> b = {1e300, -1e300, 1e300, -1e300};
    for (Vec2 c : {world.lo(), world.hi(), Vec2{world.lo().x, world.hi().y}, Vec2{world.hi().x, world.lo().y}}) {
      const auto u = geo::utmFromWgs84(wgs84FromWpx(c), zone);
      b = {std::min(b[0], u.easting_m), std::max(b[1], u.easting_m), std::min(b[2], u.northing_m),
           std::max(b[3], u.northing_m)};
    }
    return b;
  }

  std::vector<TileJob> utmEnTiles(const World& world, Pcg32& rng) const {
    std::vector<TileJob> jobs;
    const geo::UtmZone zone = utmZone(world);
    const double step = o_.utm_step_m > 0 ? o_.utm_step_m : preset_.utm_step_m;
    // UTM box inside the world, 30 m from its edges (a 600 px tile spans ~55 m).
    const auto [emin, emax, nmin, nmax] = utmBox(world, zone);
    const double margin = 32;
    const double e0 = std::ceil((emin + margin) / step) * step, n0 = std::floor((nmax - margin) / step) * step;
    for (double n = n0; n >= nmin + margin; n -= step)
      for (double e = e0; e <= emax - margin; e += step) {
        const Vec2 centre = wpxFromWgs84(geo::wgs84FromUtm(zone, e, n));
        const Vec2 shift = shiftDraw(rng);
        jobs.push_back(mercatorTile("tiles/utm-en/" + formatDouble(e) + "_" + formatDouble(n) + ".png", 600,
                                    centre - Vec2{300, 300} + shift, shift));
      }
    return jobs;
  }

  // A square Web Mercator tile at zoom 20, scale 1, whose pixel (0,0) corner is `origin` (wpx).
  static TileJob mercatorTile(std::string rel, int size, Vec2 origin, Vec2 shift) {
    TileJob t;
    t.rel = std::move(rel);
    t.width = t.height = size;
    t.wpx_from_pixel = geo::Affine2::translation(origin.x, origin.y);
    t.crs = "EPSG:3857";
    t.gt = mercGtOfOrigin(origin, 1.0);
    t.shift = shift;
    return t;
  }

  Vec2 shiftDraw(Pcg32& rng) const {
    if (o_.misregister_px <= 0) return {0, 0};
    return {rng.normal(0, o_.misregister_px), rng.normal(0, o_.misregister_px)};
  }

  std::vector<TileJob> staticTiles(const World& world, Pcg32& rng) const {
    std::vector<TileJob> jobs;
    const int s = o_.static_scale;
    const double stride = preset_.static_stride_px;
    for (double y = world.lo().y + 330; y <= world.hi().y - 330; y += stride)
      for (double x = world.lo().x + 330; x <= world.hi().x - 330; x += stride) {
        const geo::LatLon c = wgs84FromWpx({x, y});
        const std::string lat = fixed(c.lat_deg, 10), lon = fixed(c.lon_deg, 10);
        // The name is the truth: the image is centred on the rounded coordinates.
        const Vec2 centre = wpxFromWgs84({std::stod(lat), std::stod(lon)});
        const Vec2 shift = shiftDraw(rng);
        TileJob t;
        t.rel = "tiles/static/satellite_" + lat + "_" + lon + ".png";
        t.width = t.height = 640 * s;
        const Vec2 origin = centre - Vec2{320, 320} + (1.0 / s) * shift;
        t.wpx_from_pixel = geo::Affine2(1.0 / s, 0, origin.x, 0, 1.0 / s, origin.y);
        t.crs = "EPSG:3857";
        t.gt = mercGtOfOrigin(origin, 1.0 / s);
        t.shift = shift;
        t.logo_px = o_.logo_px * s;
        jobs.push_back(t);
      }
    return jobs;
  }

  std::vector<TileJob> xyzTiles(const World& world, Pcg32& rng) const {
    std::vector<TileJob> jobs;
    const auto x0 = static_cast<long long>(std::ceil(world.lo().x / 256)),
               x1 = static_cast<long long>(std::floor(world.hi().x / 256));
    const auto y0 = static_cast<long long>(std::ceil(world.lo().y / 256)),
               y1 = static_cast<long long>(std::floor(world.hi().y / 256));
    for (long long ty = y0; ty < y1; ++ty)
      for (long long tx = x0; tx < x1; ++tx) {
        const Vec2 shift = shiftDraw(rng);
        jobs.push_back(mercatorTile("tiles/xyz/20/" + std::to_string(tx) + "/" + std::to_string(ty) + ".png", 256,
                                    Vec2{256.0 * tx, 256.0 * ty} + shift, shift));
      }
    return jobs;
  }

  std::vector<TileJob> geotiffTiles(const World& world, Pcg32& rng) const {
    std::vector<TileJob> jobs;
    const geo::UtmZone zone = utmZone(world);
    const double res = 0.1, size_m = 50.0;
    const int px = static_cast<int>(std::lround(size_m / res));
    const auto [emin, emax, nmin, nmax] = utmBox(world, zone);
    for (double n = std::floor((nmax - 10) / size_m) * size_m; n - size_m >= nmin + 10; n -= size_m)
      for (double e = std::ceil((emin + 10) / size_m) * size_m; e + size_m <= emax - 10; e += size_m) {
        const Vec2 shift = shiftDraw(rng);
        const double ex = e + shift.x * res, ny = n - shift.y * res;
        // UTM pixel -> wpx is smooth; over 50 m an affine through three corners is exact to
        // well below a micrometre.
        const auto wpxOf = [&](double ee, double nn) { return wpxFromWgs84(geo::wgs84FromUtm(zone, ee, nn)); };
        const Vec2 p00 = wpxOf(ex, ny), p10 = wpxOf(ex + px * res, ny), p01 = wpxOf(ex, ny - px * res);
        TileJob t;
        t.rel = "tiles/geotiff/" + formatDouble(e) + "_" + formatDouble(n) + ".tif";
        t.width = t.height = px;
        t.wpx_from_pixel = geo::Affine2((p10.x - p00.x) / px, (p01.x - p00.x) / px, p00.x, (p10.y - p00.y) / px,
                                        (p01.y - p00.y) / px, p00.y);
        t.epsg = zone.epsg();
        t.crs = "EPSG:" + std::to_string(t.epsg);
        t.gt = {ex, res, 0, ny, 0, -res};
        t.shift = shift;
        t.geotiff = true;
        jobs.push_back(t);
      }
    return jobs;
  }

  void writeTiles(const World& world, const SatelliteRenderer& sat) {
    for (const auto& scheme : o_.schemes) {
      Pcg32 rng = Pcg32::forKey(o_.seed, fnv1a64("tiles/" + scheme));
      std::vector<TileJob> jobs;
      if (scheme == "utm-en")
        jobs = utmEnTiles(world, rng);
      else if (scheme == "static")
        jobs = staticTiles(world, rng);
      else if (scheme == "xyz")
        jobs = xyzTiles(world, rng);
      else if (scheme == "geotiff")
        jobs = geotiffTiles(world, rng);
      mkdirs("tiles/" + scheme);
      Progress progress("synth tiles " + scheme, jobs.size());
      parallelFor(
          jobs.size(), o_.threads,
          [&](std::size_t i) {
            const TileJob& t = jobs[i];
            fs::create_directories((root_ / t.rel).parent_path());
            cv::Mat img = sat.render(t.wpx_from_pixel, t.width, t.height, 1);
            if (t.logo_px > 0) drawLogo(img, t.logo_px);
            if (t.geotiff) {
              geo::GeoTiffOptions go;
              go.block_size = 256;
              geo::GeoTiffWriter w(root_ / t.rel, t.width, t.height, 3, geo::GeoTransform::fromGdal(t.gt),
                                   geo::Crs::fromEpsg(t.epsg), go, false, "synth");
              w.writeRows(0, t.height, img.data);
              w.close();
            } else {
              writeImage((root_ / t.rel).string(), img);
            }
          },
          &progress);
      std::string csv = "file,crs,width,height,gt0,gt1,gt2,gt3,gt4,gt5,shift_x_px,shift_y_px,logo_px\n";
      for (const TileJob& t : jobs) {
        csv += t.rel.substr(("tiles/" + scheme + "/").size()) + "," + t.crs + "," + std::to_string(t.width) + "," +
               std::to_string(t.height);
        for (double g : t.gt) csv += "," + formatDouble(g);
        csv += "," + formatDouble(t.shift.x) + "," + formatDouble(t.shift.y) + "," + std::to_string(t.logo_px) + "\n";
      }
      writeFileAtomic(root_ / "tiles" / scheme / "truth.csv", csv, false, "synth");
      summary_.tiles += jobs.size();
      summary_.files += jobs.size() + 1;
    }
  }

  // A drive along the road grid: no U-turns, about `length_m` long, and far enough inside the
  // world that cvml-sample's patches of every mode stay on satellite.tif (whose pixels are wpx):
  // a train patch reaches half its diagonal (source_size / 2 * sqrt 2) plus the largest camera
  // offset from the pose; a test patch's centre lies within source_size / 4 of the camera along
  // each axis (the same reach, sqrt 2 * 200 px); an orientation patch only its half diagonal. To
  // that: the traversals' lateral offset from the centreline (< 2.4 m) and a bilinear kernel.
  static double routeMarginWpx(const World& world) {
    const data::SamplerOptions so;
    const double test_reach = std::sqrt(2.0) * so.source_size / 4.0;
    return so.source_size / 2.0 * std::sqrt(2.0) + std::max(so.max_offset_px, test_reach) + 2.5 / world.metresPerWpx() +
           2.0;
  }

  std::vector<Vec2> route(const World& world, double length_m) const {
    const auto& nodes = world.roadNodes();
    const auto& edges = world.roadEdges();
    const double m = 1.0 / world.metresPerWpx();
    const double margin = routeMarginWpx(world);
    const Vec2 lo = world.lo() + Vec2{margin, margin}, hi = world.hi() - Vec2{margin, margin};
    const auto inside = [&](int n) {
      const Vec2 p = nodes[n].p;
      return p.x > lo.x && p.x < hi.x && p.y > lo.y && p.y < hi.y;
    };
    std::vector<std::vector<int>> adj(nodes.size());
    for (const auto& e : edges)
      if (inside(e.a) && inside(e.b)) {
        adj[e.a].push_back(e.b);
        adj[e.b].push_back(e.a);
      }
    const Vec2 c = 0.5 * (world.lo() + world.hi());
    int start = -1;
    double best = 1e300;
    for (std::size_t i = 0; i < nodes.size(); ++i)
      if (!adj[i].empty() && std::hypot(nodes[i].p.x - c.x, nodes[i].p.y - c.y) < best) {
        best = std::hypot(nodes[i].p.x - c.x, nodes[i].p.y - c.y);
        start = static_cast<int>(i);
      }
    if (start < 0) throw Error("synth", "the world is too small for a RobotCar route");
    Pcg32 rng = Pcg32::forKey(o_.seed, 0x70a7e);
    std::vector<int> path = {start};
    int prev = -1;
    double len = 0;
    while (len < length_m && path.size() < 10000) {
      const int cur = path.back();
      std::vector<int> options;
      for (int n : adj[cur])
        if (n != prev) options.push_back(n);
      if (options.empty()) options = adj[cur];
      const int next = options[rng.uniformInt(static_cast<std::uint32_t>(options.size()))];
      len += std::hypot(nodes[next].p.x - nodes[cur].p.x, nodes[next].p.y - nodes[cur].p.y) / m;
      prev = cur;
      path.push_back(next);
    }
    std::vector<Vec2> pts;
    for (int n : path) pts.push_back(nodes[n].p);
    return pts;
  }

  // Samples a polyline every `step` wpx with corners rounded (radius r wpx), offset to the left.
  static std::vector<std::pair<Vec2, Vec2>> sampleRoute(const std::vector<Vec2>& pts, double step, double radius,
                                                        double left) {
    std::vector<Vec2> dense;
    const auto unitv = [](Vec2 v) { return (1.0 / std::hypot(v.x, v.y)) * v; };
    dense.push_back(pts[0]);
    for (std::size_t i = 1; i + 1 < pts.size(); ++i) {
      const Vec2 a = pts[i - 1], b = pts[i], c = pts[i + 1];
      const double r =
          std::min({radius, 0.45 * std::hypot(b.x - a.x, b.y - a.y), 0.45 * std::hypot(c.x - b.x, c.y - b.y)});
      const Vec2 p0 = b - r * unitv(b - a), p1 = b + r * unitv(c - b);
      for (int k = 0; k <= 16; ++k) {  // quadratic Bezier through the corner
        const double t = k / 16.0;
        dense.push_back((1 - t) * (1 - t) * p0 + 2 * (1 - t) * t * b + t * t * p1);
      }
    }
    dense.push_back(pts.back());
    std::vector<std::pair<Vec2, Vec2>> out;  // (position, unit tangent)
    double carry = 0;
    for (std::size_t i = 0; i + 1 < dense.size(); ++i) {
      const Vec2 a = dense[i], b = dense[i + 1];
      const double seg = std::hypot(b.x - a.x, b.y - a.y);
      if (seg < 1e-9) continue;
      const Vec2 u = (1.0 / seg) * (b - a);
      for (double s = carry; s < seg; s += step) {
        const Vec2 p = a + s * u;
        // Left of the direction of travel in x-right / y-down coordinates: (u.y, -u.x).
        out.push_back({p + left * Vec2{u.y, -u.x}, u});
      }
      carry = std::fmod(carry - seg, step);
      if (carry < 0) carry += step;
    }
    return out;
  }

  void writeRobotCar(const World& world) {
    const geo::UtmZone zone = utmZone(world);
    const double m = 1.0 / world.metresPerWpx();
    const std::vector<Vec2> centreline = route(world, preset_.route_m);
    const int n_trav = preset_.traversals;
    const char* roles[] = {"training", "training", "validation", "test1", "test2", "test3"};
    struct Traversal {
      std::string date;
      std::string role;
      std::vector<Pose> poses;  // ~1 m
      std::vector<std::size_t> kept;
      Appearance look;
    };
    std::vector<Traversal> travs(n_trav);
    Pcg32 rng = Pcg32::forKey(o_.seed, 0xda7e5);
    std::int64_t day = daysFromCivil(2015, 2, 10);
    for (int k = 0; k < n_trav; ++k) {
      Traversal& tv = travs[k];
      day += 3 + rng.uniformInt(20);
      const int hour = 8 + static_cast<int>(rng.uniformInt(10)), minute = static_cast<int>(rng.uniformInt(60)),
                sec = static_cast<int>(rng.uniformInt(60));
      // Civil date of `day` for the name.
      const std::int64_t z = day + 719468, era = (z >= 0 ? z : z - 146096) / 146097;
      const std::int64_t doe = z - era * 146097, yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
      const std::int64_t doy = doe - (365 * yoe + yoe / 4 - yoe / 100), mp = (5 * doy + 2) / 153;
      const int dd = static_cast<int>(doy - (153 * mp + 2) / 5 + 1), mm = static_cast<int>(mp < 10 ? mp + 3 : mp - 9);
      const int yy = static_cast<int>(yoe + era * 400 + (mm <= 2));
      char name[32];
      std::snprintf(name, sizeof name, "%04d-%02d-%02d-%02d-%02d-%02d", yy, mm, dd, hour, minute, sec);
      tv.date = name;
      tv.role = k < 6 ? roles[k] : "training";
      tv.look = Appearance::forTime(static_cast<int>(rng.uniformInt(4)));
      const double lateral = (2.0 + rng.uniform(-0.4, 0.4)) * m;
      const auto samples = sampleRoute(centreline, 1.0 * m, 9.0 * m, lateral);
      std::int64_t t = (day * 86400 + hour * 3600 + minute * 60 + sec) * 1000000LL + rng.uniformInt(1000000);
      const double v_base = rng.uniform(6, 10), phase = rng.uniform(0, 6.28);
      for (std::size_t i = 0; i < samples.size(); ++i) {
        const auto& [p, u] = samples[i];
        Pose pose;
        pose.wpx = p;
        pose.bearing_rad = std::atan2(u.x, -u.y);  // compass: east component over north component
        pose.t_us = t;
        tv.poses.push_back(pose);
        const double v = std::max(1.5, v_base + 3 * std::sin(phase + i / 90.0));
        t += static_cast<std::int64_t>(1e6 / v);
        if (rng.uniform01() < 0.003) t += 2000000 + rng.uniformInt(6000000);  // a stop
      }
      // Thin to >= 5 m (UTM grid distance, the rule the real lists follow) between kept poses.
      for (Pose& p : tv.poses) p.utm = geo::utmFromWgs84(wgs84FromWpx(p.wpx), zone);
      std::size_t last = 0;
      tv.kept.push_back(0);
      for (std::size_t i = 1; i < tv.poses.size(); ++i)
        if (std::hypot(tv.poses[i].utm.easting_m - tv.poses[last].utm.easting_m,
                       tv.poses[i].utm.northing_m - tv.poses[last].utm.northing_m) >= 5.0) {
          tv.kept.push_back(i);
          last = i;
        }
    }
    mkdirs("robotcar/traversals");
    struct Entry {
      data::RobotCarEntry list;
      data::RobotCarLookup lookup;
      double yaw;
      Vec2 wpx;
      double bearing;
      const Appearance* look;
    };
    std::map<std::string, std::vector<Entry>> lists;  // list name -> entries
    for (auto& tv : travs) {
      std::vector<data::TraversalPose> track(tv.poses.size());
      for (std::size_t i : tv.kept) track[i].kept = true;
      for (std::size_t i = 0; i < tv.poses.size(); ++i) {
        const Pose& p = tv.poses[i];
        const geo::UtmPoint& u = p.utm;
        const double yaw = std::remainder(p.bearing_rad + 0.5 * geo::kPi, 2 * geo::kPi);
        track[i].timestamp_us = p.t_us;
        track[i].easting_m = u.easting_m;
        track[i].northing_m = u.northing_m;
        track[i].yaw_rad = yaw;
        if (!track[i].kept) continue;
        Entry en;
        en.list = data::robotCarEntry(tv.date, u.easting_m, u.northing_m);
        en.lookup = data::robotCarLookup(en.list, p.t_us);
        en.yaw = yaw;
        en.wpx = p.wpx;
        en.bearing = p.bearing_rad;
        en.look = &tv.look;
        const std::string list = tv.role == "training"     ? "training"
                                 : tv.role == "validation" ? "validation"
                                                           : tv.role + "_j";
        lists[list].push_back(en);
      }
      writeFileAtomic(root_ / "robotcar/traversals" / (tv.date + ".csv"), data::formatTraversalCsv(track), false,
                      "synth");
      summary_.files++;
    }
    // Lists are not in time order in the real release: shuffle them (seeded).
    std::vector<const Entry*> all_images;
    std::string lookup_test;
    std::vector<double> test_yaw;
    for (auto& [name, entries] : lists) {
      Pcg32 shuffle_rng = Pcg32::forKey(o_.seed, fnv1a64("robotcar/" + name));
      shuffle_rng.shuffle(entries);
      std::string list, lookup;
      std::vector<double> yaw;
      for (const Entry& e : entries) {
        list += data::formatRobotCarListLine(e.list);
        lookup += data::formatRobotCarLookupLine(e.lookup);
        yaw.push_back(e.yaw);
        all_images.push_back(&e);
      }
      writeFileAtomic(root_ / "robotcar" / (name + ".txt"), list, false, "synth");
      if (name == "training" || name == "validation") {
        writeFileAtomic(root_ / "robotcar" / ("lookup_" + name + ".txt"), lookup, false, "synth");
        data::writeNpy1D(root_ / "robotcar" / (name == "training" ? "train_yaw.npy" : "val_yaw.npy"), yaw, false);
        summary_.files += 3;
      } else {
        lookup_test += lookup;
        test_yaw.insert(test_yaw.end(), yaw.begin(), yaw.end());
        summary_.files++;
      }
    }
    // test = test1 + test2 + test3 in that order (std::map iterates test1_j, test2_j, test3_j).
    writeFileAtomic(root_ / "robotcar/lookup_test.txt", lookup_test, false, "synth");
    data::writeNpy1D(root_ / "robotcar/test_yaw.npy", test_yaw, false);
    summary_.files += 2;
    Progress progress("synth robotcar images", all_images.size());
    parallelFor(
        all_images.size(), o_.threads,
        [&](std::size_t i) {
          const Entry& e = *all_images[i];
          const GroundRenderer ground(world, *e.look);
          PinholeCamera cam;
          cam.position_wpx = e.wpx;
          cam.heading_deg = e.bearing * geo::kRadToDeg;
          cam.height_m = 1.8;
          cam.width = preset_.pin_w;
          cam.height = preset_.pin_h;
          cam.hfov_deg = preset_.hfov_deg;
          const fs::path out = root_ / "robotcar" / e.list.ground;
          fs::create_directories(out.parent_path());
          writeImage(out.string(), ground.renderPinhole(cam));
        },
        &progress);
    summary_.robotcar_images += all_images.size();
    summary_.files += all_images.size();
  }

  void writeVigor() {
    for (const std::string& city : o_.vigor_cities) writeVigorCity(city);
  }

  void writeVigorCity(const std::string& city) {
    const data::VigorCity* info = data::findVigorCity(city);
    static const std::map<std::string, geo::LatLon> kCentres = {{"NewYork", {40.7496, -73.9819}},
                                                                {"Seattle", {47.6140, -122.3350}},
                                                                {"SanFrancisco", {37.7749, -122.4194}},
                                                                {"Chicago", {41.8827, -87.6233}}};
    WorldOptions wo;
    wo.anchor = kCentres.at(city);
    wo.width_m = wo.height_m = preset_.vigor_area_m;
    wo.seed = Pcg32::forKey(o_.seed, fnv1a64("vigor/" + city)).nextU64();
    const World world = World::generate(wo);
    const double mpp = info->metres_per_pixel;
    // VIGOR's grid: image centres every 320 px at the release's nominal 0.114 m/px (36.48 m) in
    // every city, so the positive's central area is +-160 * 0.114 m and neighbours overlap by about
    // half (a panorama may lie a few pixels outside a semi-positive, as in the real files).
    const double stride_wpx = 320.0 * data::kVigorOriginalMetresPerPixel / world.metresPerWpx();
    struct Sat {
      std::string name;
      Vec2 centre;  // wpx, from the rounded name
      geo::LatLon ll;
    };
    std::vector<Sat> sats;
    const int gx = static_cast<int>(std::floor((world.hi().x - world.lo().x - 640) / stride_wpx)) + 1;
    const int gy = static_cast<int>(std::floor((world.hi().y - world.lo().y - 640) / stride_wpx)) + 1;
    if (gx < 3 || gy < 3) throw Error("synth", "VIGOR city area too small for its satellite grid");
    for (int j = 0; j < gy; ++j)
      for (int i = 0; i < gx; ++i) {
        const geo::LatLon c = wgs84FromWpx(world.lo() + Vec2{320 + i * stride_wpx, 320 + j * stride_wpx});
        const std::string lat = fixed(c.lat_deg, 10), lon = fixed(c.lon_deg, 10);
        const geo::LatLon rounded{std::stod(lat), std::stod(lon)};
        sats.push_back({"satellite_" + lat + "_" + lon + ".png", wpxFromWgs84(rounded), rounded});
      }
    // Panoramas on roads and pavements, inside the grid so that a 2 x 2 block of images covers
    // each.
    Pcg32 rng = Pcg32::forKey(wo.seed, 0x9a70);
    struct Pano {
      std::string name;
      Vec2 wpx;
      geo::LatLon ll;
      std::array<data::VigorPair, 4> pairs;  // positive first
    };
    std::vector<Pano> panos;
    const Vec2 glo = sats.front().centre + Vec2{0.55 * stride_wpx, 0.55 * stride_wpx};
    const Vec2 ghi = sats.back().centre - Vec2{0.55 * stride_wpx, 0.55 * stride_wpx};
    static const char kAlphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-";
    const int max_tries = std::max(100000, 1000 * preset_.panos_per_city);
    int tries = 0;
    for (; static_cast<int>(panos.size()) < preset_.panos_per_city && tries < max_tries; ++tries) {
      const Vec2 p{rng.uniform(glo.x, ghi.x), rng.uniform(glo.y, ghi.y)};
      const TopSample s = world.topAt(p);
      if (s.material != Material::kRoad && s.material != Material::kPavement && s.material != Material::kMarking)
        continue;
      const geo::LatLon ll = wgs84FromWpx(p);
      const std::string lat = fixed(ll.lat_deg, 6), lon = fixed(ll.lon_deg, 6);
      Pano pano;
      pano.ll = {std::stod(lat), std::stod(lon)};
      pano.wpx = wpxFromWgs84(pano.ll);
      std::string id;
      for (int k = 0; k < 22; ++k) id.push_back(kAlphabet[rng.uniformInt(64)]);
      pano.name = id + "," + lat + "," + lon + ",.jpg";
      // Nearest grid centre = the positive; the next column/row towards the panorama complete the
      // block.
      const Vec2 g = (1.0 / stride_wpx) * (pano.wpx - sats.front().centre);
      const int i0 = static_cast<int>(std::lround(g.x)), j0 = static_cast<int>(std::lround(g.y));
      const int si = g.x >= i0 ? 1 : -1, sj = g.y >= j0 ? 1 : -1;
      const int block[4][2] = {{i0, j0}, {i0 + si, j0}, {i0, j0 + sj}, {i0 + si, j0 + sj}};
      bool ok = true;
      for (int k = 0; k < 4 && ok; ++k) {
        const int i = block[k][0], j = block[k][1];
        if (i < 0 || j < 0 || i >= gx || j >= gy) {
          ok = false;
          break;
        }
        const Sat& st = sats[static_cast<std::size_t>(j) * gx + i];
        pano.pairs[k] = data::offsetFromNames(pano.ll, st.ll, mpp);
        pano.pairs[k].satellite = st.name;
      }
      // The split files hold whole pixels: a positive whose rounded offset leaves the central
      // quarter (by < 0.5 px, at a grid-cell border) is not a positive; draw another panorama.
      const double limit = data::vigorPositiveLimitPx(mpp);
      if (ok && std::max(std::fabs(std::round(pano.pairs[0].r)), std::fabs(std::round(pano.pairs[0].c))) > limit)
        ok = false;
      if (ok) panos.push_back(pano);
    }
    if (o_.vigor_panoramas > 0 && static_cast<int>(panos.size()) < o_.vigor_panoramas)
      throw Error("synth", city + ": only " + std::to_string(panos.size()) + " of " +
                               std::to_string(o_.vigor_panoramas) + " panoramas fit a " +
                               fixed(preset_.vigor_area_m, 0) + " m area (raise --vigor-area)");
    const fs::path base = fs::path("vigor") / city;
    mkdirs(base / "panorama");
    mkdirs(base / "satellite");
    mkdirs(fs::path("vigor/splits") / city);
    mkdirs("vigor/truth");
    // Split files: offsets rounded to whole pixels, written as VIGOR does ("-139.0").
    const auto line = [&](const Pano& p) {
      std::array<data::VigorPair, 4> whole = p.pairs;
      for (auto& off : whole) {
        off.r = std::round(off.r);
        off.c = std::round(off.c);
      }
      return data::formatVigorSplitLine(p.name, whole);
    };
    std::string all, train, test, list;
    std::vector<int> order(panos.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int>(i);
    rng.shuffle(order);
    for (std::size_t k = 0; k < order.size(); ++k) {
      const std::string l = line(panos[order[k]]);
      all += l;
      (k % 2 == 0 ? train : test) += l;
    }
    {
      std::vector<std::string> names;
      for (const Sat& s : sats) names.push_back(s.name);
      list = data::formatVigorSatelliteList(names);
    }
    const fs::path sp = root_ / "vigor/splits" / city;
    // The labels are exact at the city's corrected resolution, so the same text is also written
    // under the corrected names (cvml-split's default --labels corrected reads those).
    for (const char* suffix : {"", "__corrected"}) {
      writeFileAtomic(sp / ("same_area_balanced_train" + std::string(suffix) + ".txt"), train, false, "synth");
      writeFileAtomic(sp / ("same_area_balanced_test" + std::string(suffix) + ".txt"), test, false, "synth");
      writeFileAtomic(sp / ("pano_label_balanced" + std::string(suffix) + ".txt"), all, false, "synth");
    }
    writeFileAtomic(sp / "satellite_list.txt", list, false, "synth");
    json truth = world.toJson();
    truth["metres_per_pixel"] = mpp;
    json pj = json::array();
    for (const Pano& p : panos)
      pj.push_back({{"name", p.name}, {"wpx", {p.wpx.x, p.wpx.y}}, {"lat", p.ll.lat_deg}, {"lon", p.ll.lon_deg}});
    truth["panoramas"] = pj;
    writeFileAtomic(root_ / "vigor/truth" / (city + ".json"), truth.dump(1) + "\n", false, "synth");
    summary_.files += 8;

    const SatelliteRenderer sat(world, Appearance::forTime(o_.satellite_time), satelliteSampling(o_));
    Progress ps("synth vigor " + city + " satellite", sats.size());
    parallelFor(
        sats.size(), o_.threads,
        [&](std::size_t i) {
          const Sat& s = sats[i];
          const double k = mpp / geo::groundResolution(s.ll.lat_deg, kWorldZoom, 1.0);  // wpx per image px
          const geo::Affine2 a(k, 0, s.centre.x - 320 * k, 0, k, s.centre.y - 320 * k);
          writeImage((root_ / base / "satellite" / s.name).string(), sat.render(a, 640, 640));
        },
        &ps);
    Progress pp("synth vigor " + city + " panoramas", panos.size());
    const GroundRenderer ground(world, Appearance::forTime(0));
    parallelFor(
        panos.size(), o_.threads,
        [&](std::size_t i) {
          PanoramaCamera cam;
          cam.position_wpx = panos[i].wpx;
          cam.height_m = 2.5;
          cam.width = preset_.pano_w;
          cam.height = preset_.pano_w / 2;
          writeImage((root_ / base / "panorama" / panos[i].name).string(), ground.renderPanorama(cam));
        },
        &pp);
    summary_.panoramas += panos.size();
    summary_.vigor_satellites += sats.size();
    summary_.files += panos.size() + sats.size();
  }

  const SynthOptions& o_;
  fs::path root_;
  RunReport& report_;  // phases
  Preset preset_;
  SynthSummary summary_;
};

}  // namespace

Sampling satelliteSampling(const SynthOptions& o) {
  return o.point_sampling ? Sampling::kPoint : Sampling::kSensor;
}

WorldOptions mainWorldOptions(const SynthOptions& o) {
  const Preset preset = presetFor(o.size);
  WorldOptions w;
  w.seed = o.seed;
  if (o.size == SynthSize::kOxford) {
    const geo::UtmZone z = geo::parseUtmZone(data::kRobotCarUtmZone);
    Vec2 lo{1e300, 1e300}, hi{-1e300, -1e300};
    for (double e : {kOxfordEmin, kOxfordEmax})
      for (double n : {kOxfordNmin, kOxfordNmax}) {
        const Vec2 p = wpxFromWgs84(geo::wgs84FromUtm(z, e, n));
        lo = {std::min(lo.x, p.x), std::min(lo.y, p.y)};
        hi = {std::max(hi.x, p.x), std::max(hi.y, p.y)};
      }
    const Vec2 c = 0.5 * (lo + hi);
    w.anchor = wgs84FromWpx(c);
    const double mpw = geo::groundResolution(w.anchor.lat_deg, kWorldZoom, 1.0);
    w.width_m = (hi.x - lo.x) * mpw + 120;  // margin so utm-en tiles at the edges are covered
    w.height_m = (hi.y - lo.y) * mpw + 120;
  } else {
    w.anchor = o.anchor;
    w.width_m = preset.world_w_m;
    w.height_m = preset.world_h_m;
  }
  return w;
}

void SynthOptions::check() const {
  presetFor(size);
  static const std::vector<std::string> kParts = {"world", "tiles", "robotcar", "vigor"};
  static const std::vector<std::string> kSchemes = {"utm-en", "static", "xyz", "geotiff"};
  for (const auto& p : parts)
    if (std::find(kParts.begin(), kParts.end(), p) == kParts.end())
      throw Error("synth", "unknown part '" + p + "' (parts: world, tiles, robotcar, vigor)");
  for (const auto& s : schemes)
    if (std::find(kSchemes.begin(), kSchemes.end(), s) == kSchemes.end())
      throw Error("synth", "unknown tile scheme '" + s + "' (schemes: utm-en, static, xyz, geotiff)");
  for (const auto& c : vigor_cities)
    if (!data::findVigorCity(c)) throw Error("synth", "unknown VIGOR city '" + c + "'");
  if (!(misregister_px >= 0 && misregister_px <= 200)) throw Error("synth", "--misregister must be in [0, 200] px");
  if (utm_step_m < 0) throw Error("synth", "--utm-step must be positive");
  if (static_scale != 1 && static_scale != 2) throw Error("synth", "--static-scale must be 1 or 2");
  if (logo_px < 0 || logo_px > 200) throw Error("synth", "--logo-px must be in [0, 200]");
  if (threads < 1) throw Error("synth", "threads must be >= 1");
  if (pinhole_width < 0 || pinhole_height < 0 || pinhole_width > 8192 || pinhole_height > 8192)
    throw Error("synth", "--ground-size must be within 1 .. 8192 px");
  if (!(hfov_deg == 0 || (hfov_deg > 1 && hfov_deg < 170))) throw Error("synth", "--hfov must be in (1, 170) deg");
  if (panorama_width < 0 || panorama_width % 2 || panorama_width > 16384)
    throw Error("synth", "--panorama-width must be even and at most 16384 px");
  if (vigor_panoramas < 0 || vigor_panoramas > 1000000)
    throw Error("synth", "--vigor-panoramas must be in [1, 1000000]");
  if (!(vigor_area_m == 0 || (vigor_area_m >= 150 && vigor_area_m <= 20000)))
    throw Error("synth", "--vigor-area must be in [150, 20000] m");
}

SynthSummary writeSynthDataset(const SynthOptions& options) {
  options.check();
  RunReport report("cvml-synth");  // starts the clock of its timings
  AtomicDirectory out(options.output, options.overwrite, "synth", "manifest.json");
  Writer writer(options, out.tempPath(), report);
  SynthSummary summary = writer.run();
  // Outputs: the sha256 of every file (sorted paths); no inputs (everything comes from the seed).
  std::vector<fs::path> files;
  for (auto& e : fs::recursive_directory_iterator(out.tempPath()))
    if (e.is_regular_file()) files.push_back(fs::relative(e.path(), out.tempPath()));
  std::sort(files.begin(), files.end());
  std::vector<RunReport::File> outputs;
  for (const fs::path& f : files) outputs.push_back({f.generic_string(), out.tempPath() / f});
  Progress progress("synth hashing", files.size());
  report.addOutputs(outputs, options.threads, &progress);
  report.phase("hashed");
  report.options() = {{"seed", options.seed},
                      {"size", enumName(kSynthSizeNames, options.size)},
                      {"anchor", {options.anchor.lat_deg, options.anchor.lon_deg}},
                      {"parts", options.parts},
                      {"schemes", options.schemes},
                      {"misregister_px", options.misregister_px},
                      {"static_scale", options.static_scale},
                      {"satellite_time", options.satellite_time},
                      {"satellite_sampling", options.point_sampling ? "point" : "sensor"},
                      {"pinhole", {options.pinhole_width, options.pinhole_height, options.hfov_deg}},
                      {"panorama_width", options.panorama_width},
                      {"vigor_cities", options.vigor_cities},
                      {"vigor_panoramas", options.vigor_panoramas},
                      {"vigor_area_m", options.vigor_area_m}};
  report["counts"] = {{"tiles", summary.tiles},
                      {"robotcar_images", summary.robotcar_images},
                      {"panoramas", summary.panoramas},
                      {"vigor_satellites", summary.vigor_satellites}};
  report.write(out.tempPath() / "manifest.json", false, "synth", ReportUtf8::kStrict);
  summary.files = files.size() + 1;
  out.commit();
  return summary;
}

}  // namespace cvml::synth
