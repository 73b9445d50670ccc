#include "cvml/data/sampler.hpp"

#include <xxhash.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <exception>
#include <mutex>
#include <thread>

#include <nlohmann/json.hpp>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/prng.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/text.hpp"

namespace fs = std::filesystem;

namespace cvml::data {

namespace {
constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;

double wrap180(double d) {
  d = std::fmod(d, 360.0);
  if (d > 180.0) d -= 360.0;
  if (d <= -180.0) d += 360.0;
  return d;
}

// patch_from_map for centre C, patch-up at theta (clockwise from map-up), k map px per patch px.
geo::Affine2 patchFromMap(geo::Vec2 c, double theta_deg, double k, int size) {
  const double t = theta_deg * kDeg, ct = std::cos(t), st = std::sin(t);
  // R(-theta) = [cos sin; -sin cos] (y-down frame: turns the picture counter-clockwise by theta).
  const double a = ct / k, b = st / k, d = -st / k, e = ct / k;
  return {a, b, size / 2.0 - (a * c.x + b * c.y), d, e, size / 2.0 - (d * c.x + e * c.y)};
}
}  // namespace

void SamplerOptions::check() const {
  if (source_size < 16 || patch_size < 16 || source_size > 16384 || patch_size > 16384)
    throw Error("sample", "patch sizes must be within 16 .. 16384 px");
  if (!(max_offset_px >= 0)) throw Error("sample", "the maximum offset must be >= 0 px");
}

PatchSampler::PatchSampler(const geo::RasterReader& map, const geo::Crs& pose_crs, const SamplerOptions& options)
    : map_(map), options_(options) {
  options_.check();
  const geo::Crs wgs84 = geo::Crs::fromEpsg(4326);
  to_wgs84_ = std::make_unique<geo::CrsTransform>(pose_crs, wgs84);
  wgs84_to_map_ = std::make_unique<geo::CrsTransform>(wgs84, map.crs());
}

PatchSampler::~PatchSampler() = default;

PatchSampler::MapPose PatchSampler::toMap(const Pose& pose) const {
  const geo::Vec2 ll = to_wgs84_->apply({pose.x, pose.y});  // (lon, lat)
  // 1 m along the heading on the WGS84 ellipsoid (meridian and prime-vertical radii).
  constexpr double a = 6378137.0, e2 = 0.00669437999014132;
  const double lat = ll.y * kDeg, s2 = std::sin(lat) * std::sin(lat);
  const double m_radius = a * (1 - e2) / std::pow(1 - e2 * s2, 1.5), n_radius = a / std::sqrt(1 - e2 * s2);
  const double h = pose.heading_deg * kDeg;
  const geo::Vec2 ahead{ll.x + std::sin(h) / (n_radius * std::cos(lat)) / kDeg, ll.y + std::cos(h) / m_radius / kDeg};
  const geo::Vec2 p = map_.geoTransform().pixelFromWorld(wgs84_to_map_->apply(ll));
  const geo::Vec2 q = map_.geoTransform().pixelFromWorld(wgs84_to_map_->apply(ahead));
  const geo::Vec2 d = q - p;
  MapPose out;
  out.px = p;
  out.heading_deg = std::atan2(d.x, -d.y) / kDeg;
  out.metres_per_px = 1.0 / std::hypot(d.x, d.y);
  return out;
}

std::vector<PatchGeometry> PatchSampler::geometries(const MapPose& mp, std::size_t index) const {
  const int S = options_.patch_size;
  const double k = static_cast<double>(options_.source_size) / S;
  std::vector<PatchGeometry> out;
  const auto make = [&](geo::Vec2 centre, double theta, int orientation) {
    PatchGeometry g;
    g.patch_from_map = patchFromMap(centre, theta, k, S);
    g.cam_map = mp.px;
    g.cam_patch = g.patch_from_map.apply(mp.px);
    g.theta_deg = theta;
    g.heading_deg = wrap180(mp.heading_deg - theta);
    g.mpp = mp.metres_per_px * k;
    g.orientation = orientation;
    return g;
  };
  switch (options_.mode) {
    case SampleMode::kTrain: {
      Pcg32 rng = Pcg32::forKey(options_.seed, index);
      const double angle = rng.uniform(0, 2 * kPi);
      const double u = rng.uniform01();
      const double radius = options_.max_offset_px *
                            (options_.offset_distribution == OffsetDistribution::kDisc ? std::sqrt(u) : u);
      // Offset of the camera from the patch centre in the (rotated) patch frame, source pixels;
      // the centre in the map is the camera minus that offset turned into the map frame.
      const double ox = radius * std::cos(angle), oy = radius * std::sin(angle);
      const double t = mp.heading_deg * kDeg, ct = std::cos(t), st = std::sin(t);
      const geo::Vec2 centre{mp.px.x - (ct * ox - st * oy), mp.px.y - (st * ox + ct * oy)};
      out.push_back(make(centre, mp.heading_deg, -1));
      break;
    }
    case SampleMode::kTest: {
      // North-up windows of source_size on a stride of half of it; the pose takes the window whose
      // centre is closest, then the window turns to the heading about its centre.
      const double stride = options_.source_size / 2.0;
      const int nx = std::max(1, static_cast<int>(std::floor(map_.width() / stride)) - 1);
      const int ny = std::max(1, static_cast<int>(std::floor(map_.height() / stride)) - 1);
      const int i = std::clamp(static_cast<int>(std::lround(mp.px.x / stride)), 1, nx);
      const int j = std::clamp(static_cast<int>(std::lround(mp.px.y / stride)), 1, ny);
      out.push_back(make({i * stride, j * stride}, mp.heading_deg, -1));
      break;
    }
    case SampleMode::kOrientations: {
      const int cls = static_cast<int>(std::lround(mp.heading_deg / 22.5)) % 16;
      for (int kk = 0; kk < 16; ++kk) {
        PatchGeometry g = make(mp.px, kk * 22.5, kk);
        g.heading_class = (cls + 16) % 16;
        out.push_back(g);
      }
      break;
    }
  }
  return out;
}

std::size_t PatchSampler::warp(const PatchGeometry& g, std::uint8_t* rgb) const {
  const int S = options_.patch_size;
  const double k = static_cast<double>(options_.source_size) / S;
  const geo::Affine2 map_from_patch = g.patch_from_map.inverse();
  // The map window the patch needs (+2 px for the bilinear taps).
  double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
  for (geo::Vec2 c : {geo::Vec2{0, 0}, geo::Vec2{double(S), 0}, geo::Vec2{0, double(S)}, geo::Vec2{double(S), double(S)}}) {
    const geo::Vec2 m = map_from_patch.apply(c);
    x0 = std::min(x0, m.x);
    y0 = std::min(y0, m.y);
    x1 = std::max(x1, m.x);
    y1 = std::max(y1, m.y);
  }
  const int wx0 = static_cast<int>(std::floor(x0)) - 2, wy0 = static_cast<int>(std::floor(y0)) - 2;
  const int ww = static_cast<int>(std::ceil(x1)) + 2 - wx0, wh = static_cast<int>(std::ceil(y1)) + 2 - wy0;
  std::vector<std::uint8_t> win(static_cast<std::size_t>(ww) * wh * 3), mask(static_cast<std::size_t>(ww) * wh);
  map_.readWindow(wx0, wy0, ww, wh, win.data(), mask.data());
  // Shrinking by more than 1.5x: average n x n bilinear samples over each output pixel's footprint
  // (area prefilter) in the same single resampling.
  const int n = k > 1.5 ? static_cast<int>(std::ceil(k)) : 1;
  const double a = map_from_patch.a(), b = map_from_patch.b(), d = map_from_patch.d(), e = map_from_patch.e();
  std::size_t invalid = 0;
  const float inv = 1.0f / static_cast<float>(n * n);
  for (int r = 0; r < S; ++r) {
    std::uint8_t* out = rgb + static_cast<std::size_t>(r) * S * 3;
    for (int c = 0; c < S; ++c) {
      float acc[3] = {0, 0, 0};
      bool ok = true;
      for (int sy = 0; sy < n && ok; ++sy)
        for (int sx = 0; sx < n; ++sx) {
          const double px = c + (sx + 0.5) / n, py = r + (sy + 0.5) / n;
          // Map corner-frame coordinates -> window pixel-centre indices.
          const double u = a * px + b * py + map_from_patch.c() - 0.5 - wx0;
          const double v = d * px + e * py + map_from_patch.f() - 0.5 - wy0;
          const int iu = static_cast<int>(std::floor(u)), iv = static_cast<int>(std::floor(v));
          if (iu < 0 || iv < 0 || iu + 1 >= ww || iv + 1 >= wh) {
            ok = false;
            break;
          }
          const std::size_t i00 = static_cast<std::size_t>(iv) * ww + iu;
          if (!mask[i00] || !mask[i00 + 1] || !mask[i00 + ww] || !mask[i00 + ww + 1]) {
            ok = false;
            break;
          }
          const float fu = static_cast<float>(u - iu), fv = static_cast<float>(v - iv);
          const float w00 = (1 - fu) * (1 - fv), w01 = fu * (1 - fv), w10 = (1 - fu) * fv, w11 = fu * fv;
          const std::uint8_t* p00 = &win[3 * i00];
          const std::uint8_t* p10 = &win[3 * (i00 + ww)];
          for (int ch = 0; ch < 3; ++ch)
            acc[ch] += w00 * p00[ch] + w01 * p00[3 + ch] + w10 * p10[ch] + w11 * p10[3 + ch];
        }
      if (!ok) {
        out[3 * c] = out[3 * c + 1] = out[3 * c + 2] = 0;
        ++invalid;
        continue;
      }
      for (int ch = 0; ch < 3; ++ch)
        out[3 * c + ch] = static_cast<std::uint8_t>(std::min(255.0f, acc[ch] * inv + 0.5f));
    }
  }
  return invalid;
}

std::uint64_t patchChecksum(const std::uint8_t* rgb, std::size_t bytes) { return XXH3_64bits(rgb, bytes); }

SampleReport runSampleJob(const SampleJob& job) {
  job.sampler.check();
  AtomicDirectory out_dir(job.output_dir, job.overwrite, "sample");
  const geo::RasterReader map(job.map, "sample");
  const PatchSampler sampler(map, job.pose_crs, job.sampler);
  struct Task {
    std::size_t pose;
    PatchGeometry g;
    std::string name;
    std::uint64_t checksum = 0;
    std::size_t invalid = 0;
    bool skip = false;
  };
  std::vector<Task> tasks;
  SampleReport report;
  report.poses = job.poses.size();
  for (std::size_t i = 0; i < job.poses.size(); ++i) {
    const Pose& p = job.poses[i];
    PatchSampler::MapPose mp;
    try {
      mp = sampler.toMap(p);
    } catch (const Error& e) {
      throw Error("sample", where(p.source, p.line) + ": pose (" + formatDouble(p.x) + ", " + formatDouble(p.y) +
                                "): " + e.message());
    }
    const bool inside = mp.px.x >= 0 && mp.px.y >= 0 && mp.px.x < map.width() && mp.px.y < map.height();
    if (!inside) {
      if (job.sampler.edge != EdgePolicy::kSkip)
        throw Error("sample", where(p.source, p.line) + ": pose (" + formatDouble(p.x) + ", " + formatDouble(p.y) +
                                  ") is outside the map " + job.map.string() + " (map pixel " +
                                  formatDouble(std::round(mp.px.x)) + ", " + formatDouble(std::round(mp.px.y)) + ")");
      ++report.skipped;
      continue;
    }
    for (const PatchGeometry& g : sampler.geometries(mp, i)) {
      Task t;
      t.pose = i;
      t.g = g;
      t.name = g.orientation >= 0 ? std::to_string(i) + "_" + (g.orientation < 10 ? "0" : "") + std::to_string(g.orientation) + ".png"
                                  : std::to_string(i) + ".png";
      tasks.push_back(std::move(t));
    }
  }
  const int S = job.sampler.patch_size;
  const fs::path tmp = out_dir.tempPath();
  std::atomic<std::size_t> next{0};
  std::exception_ptr error;
  std::mutex error_mutex;
  Progress progress(job.label, tasks.size());
  const auto worker = [&] {
    std::vector<std::uint8_t> rgb(static_cast<std::size_t>(S) * S * 3);
    for (;;) {
      const std::size_t i = next++;
      if (i >= tasks.size()) return;
      Task& t = tasks[i];
      try {
        {
          std::lock_guard<std::mutex> lock(error_mutex);
          if (error) return;
        }
        t.invalid = sampler.warp(t.g, rgb.data());
        if (t.invalid) {
          const Pose& p = job.poses[t.pose];
          if (job.sampler.edge == EdgePolicy::kError)
            throw Error("sample", where(p.source, p.line) + ": the patch of pose (" + formatDouble(p.x) + ", " +
                                      formatDouble(p.y) + ") leaves the map or meets nodata (" +
                                      std::to_string(t.invalid) + " px; use --edge skip or pad)");
          if (job.sampler.edge == EdgePolicy::kSkip) {
            t.skip = true;
            progress.add();
            continue;
          }
        }
        t.checksum = patchChecksum(rgb.data(), rgb.size());
        if (job.write_images) {
          cv::Mat img(S, S, CV_8UC3, rgb.data()), bgr;
          cv::cvtColor(img, bgr, cv::COLOR_RGB2BGR);
          if (!cv::imwrite((tmp / t.name).string(), bgr, {cv::IMWRITE_PNG_COMPRESSION, 1}))
            throw Error("sample", (job.output_dir / t.name).string() + ": cannot write");
        }
      } catch (...) {
        std::lock_guard<std::mutex> lock(error_mutex);
        if (!error) error = std::current_exception();
        return;
      }
      progress.add();
    }
  };
  std::vector<std::thread> pool;
  for (int k = 1; k < std::max(1, job.threads); ++k) pool.emplace_back(worker);
  worker();
  for (auto& th : pool) th.join();
  if (error) std::rethrow_exception(error);
  progress.finish();

  std::string csv = std::string(kManifestHeader) + "\n";
  for (const Task& t : tasks) {
    if (t.skip) {
      ++report.skipped;
      continue;
    }
    if (t.invalid) ++report.padded;
    ++report.patches;
    const Pose& p = job.poses[t.pose];
    const auto& m = t.g.patch_from_map;
    char sum[24];
    std::snprintf(sum, sizeof sum, "%016llx", static_cast<unsigned long long>(t.checksum));
    csv += p.ground + "," + t.name + "," + formatDouble(t.g.cam_patch.x) + "," + formatDouble(t.g.cam_patch.y) + "," +
           formatDouble(t.g.heading_deg) + "," + formatDouble(t.g.mpp) + "," + formatDouble(p.x) + "," + formatDouble(p.y) +
           "," + formatDouble(t.g.cam_map.x) + "," + formatDouble(t.g.cam_map.y) + "," + formatDouble(m.a()) + "," +
           formatDouble(m.b()) + "," + formatDouble(m.c()) + "," + formatDouble(m.d()) + "," + formatDouble(m.e()) + "," +
           formatDouble(m.f()) + "," + std::to_string(job.sampler.seed) + "," + sum + "\n";
  }
  writeFileAtomic(tmp / "manifest.csv", csv, false, "sample");
  const char* modes[] = {"train", "test", "orientations"};
  const char* edges[] = {"error", "skip", "pad"};
  nlohmann::json rep = {{"tool", "cvml-sample"},
                        {"map", fs::absolute(job.map).lexically_normal().string()},
                        {"mode", modes[static_cast<int>(job.sampler.mode)]},
                        {"edge", edges[static_cast<int>(job.sampler.edge)]},
                        {"source_size_px", job.sampler.source_size},
                        {"patch_size_px", job.sampler.patch_size},
                        {"seed", job.sampler.seed},
                        {"images", job.write_images},
                        {"poses", report.poses},
                        {"patches", report.patches},
                        {"skipped", report.skipped},
                        {"padded", report.padded}};
  writeFileAtomic(tmp / "report.json", rep.dump(2) + "\n", false, "sample");
  out_dir.commit();
  return report;
}

}  // namespace cvml::data
