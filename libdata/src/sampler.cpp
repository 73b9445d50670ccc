#include "cvml/data/sampler.hpp"

#include <emmintrin.h>
#include <xxhash.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/common/prng.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/text.hpp"
#include "cvml/geo/geodesic.hpp"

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

struct PatchSampler::Prefiltered {
  std::once_flag once;
  cv::Mat rgbx;  // empty when the map is not in memory
};

PatchSampler::PatchSampler(const geo::RasterReader& map, const geo::Crs& pose_crs, const SamplerOptions& options)
    : map_(map), options_(options), prefiltered_(std::make_unique<Prefiltered>()) {
  options_.check();
  const geo::Crs wgs84 = geo::Crs::fromEpsg(4326);
  to_wgs84_ = std::make_unique<geo::CrsTransform>(pose_crs, wgs84);
  wgs84_to_map_ = std::make_unique<geo::CrsTransform>(wgs84, map.crs());
}

PatchSampler::~PatchSampler() = default;

PatchSampler::MapPose PatchSampler::toMap(const Pose& pose) const {
  const geo::Vec2 ll = to_wgs84_->apply({pose.x, pose.y});  // (lon, lat)
  // 1 m along the heading on the WGS84 ellipsoid.
  const geo::LatLon a = geo::geodesicDirect({ll.y, ll.x}, pose.heading_deg, 1.0);
  const geo::Vec2 ahead{a.lon_deg, a.lat_deg};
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
      const double radius =
          options_.max_offset_px * (options_.offset_distribution == OffsetDistribution::kDisc ? std::sqrt(u) : u);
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

void PatchSampler::prepare(int threads) const {
  const std::uint8_t* whole = map_.wholeRgbx(threads);
  if (whole && prefilters()) ensurePrefiltered(whole, threads);
}

void PatchSampler::ensurePrefiltered(const std::uint8_t* whole, int threads) const {
  std::call_once(prefiltered_->once, [&] {
    prefiltered_->rgbx.create(map_.height(), map_.width(), CV_8UC4);
    prefilterWhole(whole, prefiltered_->rgbx.data, threads);
  });
}

bool PatchSampler::prefilterInto(std::uint8_t* rgbx, int threads) const {
  const std::uint8_t* whole = map_.wholeRgbx(threads);
  if (!whole || !prefilters()) return false;
  prefilterWhole(whole, rgbx, threads);
  return true;
}

void PatchSampler::adoptPrefiltered(const std::uint8_t* rgbx) const {
  std::call_once(prefiltered_->once, [&] {
    prefiltered_->rgbx = cv::Mat(map_.height(), map_.width(), CV_8UC4, const_cast<std::uint8_t*>(rgbx));
  });
}

void PatchSampler::prefilterWhole(const std::uint8_t* whole, std::uint8_t* dst, int threads) const {
  const double k = static_cast<double>(options_.source_size) / options_.patch_size;
  const double sigma = 0.5 * std::sqrt(std::max(0.0, k * k - 1.0));
  const int W = map_.width(), H = map_.height();
  const cv::Mat full(H, W, CV_8UC4, const_cast<std::uint8_t*>(whole));
  cv::Mat result(H, W, CV_8UC4, dst);
  // Fixed bands of 256 rows, each blurred with real neighbour rows as padding (BORDER_ISOLATED,
  // so OpenCV sees exactly the padded band): the result does not depend on the thread count.
  const int pad = static_cast<int>(std::ceil(4 * sigma)) + 2, band_rows = 256;
  const int bands = (H + band_rows - 1) / band_rows;
  parallelFor(static_cast<std::size_t>(bands), threads, [&](std::size_t band) {
    const int r0 = static_cast<int>(band) * band_rows, r1 = std::min(H, r0 + band_rows);
    const int p0 = std::max(0, r0 - pad), p1 = std::min(H, r1 + pad);
    cv::Mat out;
    cv::GaussianBlur(full.rowRange(p0, p1), out, cv::Size(0, 0), sigma, sigma,
                     cv::BORDER_REPLICATE | cv::BORDER_ISOLATED);
    out.rowRange(r0 - p0, r1 - p0).copyTo(result.rowRange(r0, r1));
  });
}

std::size_t PatchSampler::warp(const PatchGeometry& g, std::uint8_t* rgb) const {
  const int S = options_.patch_size;
  const double k = static_cast<double>(options_.source_size) / S;
  const geo::Affine2 map_from_patch = g.patch_from_map.inverse();
  // Footprint of the patch in the map, + 2 px for the bilinear taps and the prefilter.
  double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
  for (geo::Vec2 c :
       {geo::Vec2{0, 0}, geo::Vec2{double(S), 0}, geo::Vec2{0, double(S)}, geo::Vec2{double(S), double(S)}}) {
    const geo::Vec2 m = map_from_patch.apply(c);
    x0 = std::min(x0, m.x);
    y0 = std::min(y0, m.y);
    x1 = std::max(x1, m.x);
    y1 = std::max(y1, m.y);
  }
  const bool prefilter = k > 1.5;
  const int margin = prefilter ? 2 + static_cast<int>(std::ceil(1.5 * k)) : 2;
  int wx0 = static_cast<int>(std::floor(x0)) - margin, wy0 = static_cast<int>(std::floor(y0)) - margin;
  int ww = static_cast<int>(std::ceil(x1)) + margin - wx0, wh = static_cast<int>(std::ceil(y1)) + margin - wy0;
  const bool inside = wx0 >= 0 && wy0 >= 0 && wx0 + ww <= map_.width() && wy0 + wh <= map_.height();

  // Source pixels: straight from the decoded map when it is in memory (no copy), else a window.
  cv::Mat src, src_mask;
  std::vector<std::uint8_t> win, win_mask;
  const double sigma = 0.5 * std::sqrt(std::max(0.0, k * k - 1.0));
  const std::uint8_t* whole = inside ? map_.wholeRgbx() : nullptr;
  if (whole && prefilter) {
    ensurePrefiltered(whole, 1);
    src = prefiltered_->rgbx;
    if (map_.wholeMask())
      src_mask = cv::Mat(map_.height(), map_.width(), CV_8UC1, const_cast<std::uint8_t*>(map_.wholeMask()));
    wx0 = wy0 = 0;
  } else if (whole) {
    src = cv::Mat(map_.height(), map_.width(), CV_8UC4, const_cast<std::uint8_t*>(whole));
    if (map_.wholeMask())
      src_mask = cv::Mat(map_.height(), map_.width(), CV_8UC1, const_cast<std::uint8_t*>(map_.wholeMask()));
    wx0 = wy0 = 0;
  } else {
    win.resize(static_cast<std::size_t>(ww) * wh * 3);
    win_mask.resize(static_cast<std::size_t>(ww) * wh);
    map_.readWindow(wx0, wy0, ww, wh, win.data(), win_mask.data());
    src = cv::Mat(wh, ww, CV_8UC3, win.data());
    if (!inside || map_.hasMask()) src_mask = cv::Mat(wh, ww, CV_8UC1, win_mask.data());
    if (prefilter) {
      // Area prefilter before the one interpolation: a Gaussian of sigma = sqrt(k^2 - 1) / 2 map
      // pixels (the anti-aliasing width for a k-fold shrink; symmetric, so no shift).
      cv::GaussianBlur(src, src, cv::Size(0, 0), sigma, sigma, cv::BORDER_REPLICATE);
    }
    cv::Mat rgbx;
    cv::cvtColor(src, rgbx, cv::COLOR_RGB2RGBA);
    src = rgbx;
  }
  // One bilinear pass. Source coordinates are stepped in 32.32 fixed point along each row (drift
  // < 1e-6 px over a row) and the taps are weighted in 1/128 px (7-bit weights, products in 14
  // bits, rounded). Pixel-corner frames on both sides: the centre of patch pixel (c, r) maps to
  // map_from_patch(c + 0.5, r + 0.5), which is source pixel-centre index (u - 0.5, v - 0.5).
  const double a = map_from_patch.a(), b = map_from_patch.b(), d = map_from_patch.d(), e = map_from_patch.e();
  const int sw = src.cols, sh = src.rows;
  const std::size_t stride = src.step;
  const std::uint8_t* base = src.data;
  const std::uint8_t* mbase = src_mask.empty() ? nullptr : src_mask.data;
  const std::size_t mstride = src_mask.empty() ? 0 : src_mask.step;
  constexpr double kOne = 4294967296.0;  // 2^32
  const auto du = static_cast<std::int64_t>(std::llround(a * kOne)),
             dv = static_cast<std::int64_t>(std::llround(d * kOne));
  std::size_t invalid = 0;
  // Every tap inside the source: the footprint (+ margin) lies inside it.
  const bool all_inside = x0 - wx0 >= 1 && y0 - wy0 >= 1 && x1 - wx0 + 1 < sw && y1 - wy0 + 1 < sh;
  // Output in 32 x 32 tiles: a rotated row would otherwise touch a new source cache line per pixel.
  constexpr int kTile = 32;
  for (int ty = 0; ty < S; ty += kTile)
    for (int tx = 0; tx < S; tx += kTile) {
      const int c1 = std::min(S, tx + kTile);
      for (int r = ty; r < std::min(S, ty + kTile); ++r) {
        const double u0 = a * (tx + 0.5) + b * (r + 0.5) + map_from_patch.c() - 0.5 - wx0;
        const double v0 = d * (tx + 0.5) + e * (r + 0.5) + map_from_patch.f() - 0.5 - wy0;
        std::int64_t U = std::llround(u0 * kOne), V = std::llround(v0 * kOne);
        std::uint8_t* out = rgb + (static_cast<std::size_t>(r) * S + tx) * 3;
        for (int c = tx; c < c1; ++c, U += du, V += dv, out += 3) {
          const std::int64_t iu = U >> 32, iv = V >> 32;  // floor (arithmetic shift)
          if (!all_inside && (iu < 0 || iv < 0 || iu + 1 >= sw || iv + 1 >= sh)) {
            out[0] = out[1] = out[2] = 0;
            ++invalid;
            continue;
          }
          if (mbase) {
            const std::uint8_t* m0 = mbase + static_cast<std::size_t>(iv) * mstride + iu;
            if (!(m0[0] & m0[1] & m0[mstride] & m0[mstride + 1])) {
              out[0] = out[1] = out[2] = 0;
              ++invalid;
              continue;
            }
          }
          // 7-bit weights (1/128 px); two horizontal taps interleaved per channel so that one
          // madd gives p00 * w00 + p01 * w01 for R, G, B, X at once (SSE2).
          const int fu = static_cast<int>((U >> 25) & 0x7f), fv = static_cast<int>((V >> 25) & 0x7f);
          const std::uint8_t* p0 = base + static_cast<std::size_t>(iv) * stride + 4 * static_cast<std::size_t>(iu);
          const std::uint8_t* p1 = p0 + stride;
          std::uint32_t t00, t01, t10, t11;
          std::memcpy(&t00, p0, 4);
          std::memcpy(&t01, p0 + 4, 4);
          std::memcpy(&t10, p1, 4);
          std::memcpy(&t11, p1 + 4, 4);
          const __m128i zero = _mm_setzero_si128();
          const __m128i top = _mm_unpacklo_epi8(
              _mm_unpacklo_epi8(_mm_cvtsi32_si128(static_cast<int>(t00)), _mm_cvtsi32_si128(static_cast<int>(t01))),
              zero);
          const __m128i bot = _mm_unpacklo_epi8(
              _mm_unpacklo_epi8(_mm_cvtsi32_si128(static_cast<int>(t10)), _mm_cvtsi32_si128(static_cast<int>(t11))),
              zero);
          const int w00 = (128 - fu) * (128 - fv), w01 = fu * (128 - fv), w10 = (128 - fu) * fv, w11 = fu * fv;
          const __m128i wt = _mm_set1_epi32((w01 << 16) | w00), wb = _mm_set1_epi32((w11 << 16) | w10);
          __m128i acc = _mm_add_epi32(_mm_madd_epi16(top, wt), _mm_madd_epi16(bot, wb));
          acc = _mm_srli_epi32(_mm_add_epi32(acc, _mm_set1_epi32(1 << 13)), 14);
          const __m128i packed = _mm_packus_epi16(_mm_packs_epi32(acc, zero), zero);
          const auto px = static_cast<std::uint32_t>(_mm_cvtsi128_si32(packed));
          out[0] = static_cast<std::uint8_t>(px);
          out[1] = static_cast<std::uint8_t>(px >> 8);
          out[2] = static_cast<std::uint8_t>(px >> 16);
        }
      }
    }
  return invalid;
}

std::uint64_t patchChecksum(const std::uint8_t* rgb, std::size_t bytes) {
  return XXH3_64bits(rgb, bytes);
}

}  // namespace cvml::data
