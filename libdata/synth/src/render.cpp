#include "cvml/synth/render.hpp"

#include <algorithm>
#include <cmath>
#include <functional>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "cvml/common/error.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/common/prng.hpp"

namespace cvml::synth {

namespace {

double cross(Vec2 a, Vec2 b) {
  return a.x * b.y - a.y * b.x;
}

std::vector<Vec2> convexHull(std::vector<Vec2> p) {
  std::sort(p.begin(), p.end(), [](Vec2 a, Vec2 b) { return a.x < b.x || (a.x == b.x && a.y < b.y); });
  if (p.size() < 3) return p;
  std::vector<Vec2> h(2 * p.size());
  std::size_t k = 0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    while (k >= 2 && cross(h[k - 1] - h[k - 2], p[i] - h[k - 2]) <= 0) --k;
    h[k++] = p[i];
  }
  for (std::size_t i = p.size() - 1, t = k + 1; i > 0; --i) {
    while (k >= t && cross(h[k - 1] - h[k - 2], p[i - 1] - h[k - 2]) <= 0) --k;
    h[k++] = p[i - 1];
  }
  h.resize(k - 1);
  return h;
}

// Value noise in [-1, 1] on an integer lattice of spacing `scale` wpx, smooth-step interpolated.
// Lattice values come from SplitMix64 of (ix, iy, salt): identical on every machine.
float latticeValue(std::int64_t ix, std::int64_t iy, std::uint64_t salt) {
  const std::uint64_t h = SplitMix64::mix(static_cast<std::uint64_t>(ix) * 0x9e3779b97f4a7c15ULL ^
                                          SplitMix64::mix(static_cast<std::uint64_t>(iy) + salt));
  return static_cast<float>(static_cast<double>(h >> 11) * 0x1.0p-52 - 1.0);
}

float valueNoise(Vec2 p, double scale, std::uint64_t salt) {
  const double x = p.x / scale, y = p.y / scale;
  const double fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<std::int64_t>(fx), iy = static_cast<std::int64_t>(fy);
  const float tx = static_cast<float>(x - fx), ty = static_cast<float>(y - fy);
  const float sx = tx * tx * (3 - 2 * tx), sy = ty * ty * (3 - 2 * ty);
  const float a = latticeValue(ix, iy, salt), b = latticeValue(ix + 1, iy, salt);
  const float c = latticeValue(ix, iy + 1, salt), d = latticeValue(ix + 1, iy + 1, salt);
  return (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy;
}

std::uint8_t toByte(float v) {
  return static_cast<std::uint8_t>(std::lround(std::clamp(v, 0.0f, 255.0f)));
}

// Rows [0, rows) in bands of 8 (the sensor sampler's block) handed out to `threads` threads as
// they finish: dense and empty parts of a world render at different speeds, and one band per
// thread left a thread idle while the other finished the busy half. Every row is computed on its
// own, so the bytes do not depend on the bands.
void parallelRows(int rows, int threads, const std::function<void(int, int)>& fn) {
  constexpr int kBand = 8;
  const auto bands = static_cast<std::size_t>((rows + kBand - 1) / kBand);
  parallelFor(bands, threads, [&](std::size_t b) {
    const int r0 = static_cast<int>(b) * kBand;
    fn(r0, std::min(rows, r0 + kBand));
  });
}

}  // namespace

Appearance Appearance::forTime(int index) {
  Appearance a;
  switch (((index % 4) + 4) % 4) {
    case 0:
      break;
    case 1:
      a.sun_azimuth_deg = 255;
      a.sun_elevation_deg = 18;
      a.gain = {1.12f, 0.98f, 0.82f};
      a.brightness = 0.9;
      break;
    case 2:
      a.sun_azimuth_deg = 180;
      a.sun_elevation_deg = 60;
      a.gain = {0.92f, 0.97f, 1.05f};
      a.brightness = 0.85;
      a.shadow_darkness = 0.85;
      break;
    case 3:
      a.sun_azimuth_deg = 95;
      a.sun_elevation_deg = 25;
      a.gain = {1.02f, 1.0f, 0.95f};
      break;
  }
  if (index >= 4) {
    a.sun_azimuth_deg += 7.0 * (index / 4);
    a.brightness *= 1.0 - 0.03 * ((index / 4) % 3);
  }
  return a;
}

// Shadow polygons of every building and tree for one sun, with their own grid index.
struct SatelliteRenderer::Shadows {
  struct Poly {
    ConvexPolygon poly;
    double caster_height_m;
    int building = -1, tree = -1;
  };
  std::vector<Poly> polys;
  Vec2 lo;
  int cols = 0, rows = 0;
  std::vector<std::vector<int>> cells;
  static constexpr double kCell = 128.0;

  Shadows(const World& w, const Appearance& a) {
    const double az = a.sun_azimuth_deg * geo::kDegToRad;
    const double tan_el = std::tan(std::clamp(a.sun_elevation_deg, 5.0, 90.0) * geo::kDegToRad);
    const Vec2 away{-std::sin(az), std::cos(az)};  // wpx direction the shadows fall (away from the sun)
    const double m = 1.0 / w.metresPerWpx();
    for (std::size_t b = 0; b < w.buildings().size(); ++b) {
      const Building& bd = w.buildings()[b];
      const double len = bd.height_m / tan_el * m;
      for (const auto& part : bd.parts) {
        std::vector<Vec2> pts = part.pts;
        for (const Vec2& q : part.pts) pts.push_back(q + len * away);
        Poly p;
        p.poly.pts = convexHull(pts);
        p.poly.finish();
        p.caster_height_m = bd.height_m;
        p.building = static_cast<int>(b);
        polys.push_back(std::move(p));
      }
    }
    for (std::size_t t = 0; t < w.trees().size(); ++t) {
      const Tree& tr = w.trees()[t];
      std::vector<Vec2> pts;
      const double r = tr.radius_m * m;
      for (double l : {tr.crown_base_m / tan_el * m, tr.height_m / tan_el * m})
        for (int k = 0; k < 12; ++k) {
          const double ang = 2 * geo::kPi * k / 12;
          pts.push_back(tr.centre + Vec2{r * std::cos(ang), r * std::sin(ang)} + l * away);
        }
      Poly p;
      p.poly.pts = convexHull(pts);
      p.poly.finish();
      p.caster_height_m = tr.height_m;
      p.tree = static_cast<int>(t);
      polys.push_back(std::move(p));
    }
    lo = w.lo() - Vec2{2048, 2048};
    const Vec2 hi = w.hi() + Vec2{2048, 2048};
    cols = static_cast<int>(std::ceil((hi.x - lo.x) / kCell));
    rows = static_cast<int>(std::ceil((hi.y - lo.y) / kCell));
    cells.assign(static_cast<std::size_t>(cols) * rows, {});
    for (std::size_t i = 0; i < polys.size(); ++i) {
      const auto& pl = polys[i].poly;
      const int c0 = std::max(0, static_cast<int>((pl.lo.x - lo.x) / kCell));
      const int r0 = std::max(0, static_cast<int>((pl.lo.y - lo.y) / kCell));
      const int c1 = std::min(cols - 1, static_cast<int>((pl.hi.x - lo.x) / kCell));
      const int r1 = std::min(rows - 1, static_cast<int>((pl.hi.y - lo.y) / kCell));
      for (int r = r0; r <= r1; ++r)
        for (int c = c0; c <= c1; ++c) cells[static_cast<std::size_t>(r) * cols + c].push_back(static_cast<int>(i));
    }
  }

  bool shadowed(Vec2 p, const TopSample& s) const {
    const int c = static_cast<int>(std::floor((p.x - lo.x) / kCell));
    const int r = static_cast<int>(std::floor((p.y - lo.y) / kCell));
    if (c < 0 || r < 0 || c >= cols || r >= rows) return false;
    for (int i : cells[static_cast<std::size_t>(r) * cols + c]) {
      const Poly& sp = polys[i];
      if (sp.caster_height_m <= s.height_m + 0.05) continue;
      if (sp.building >= 0 && sp.building == s.building) continue;
      if (sp.tree >= 0 && sp.tree == s.tree) continue;
      if (sp.poly.contains(p)) return true;
    }
    return false;
  }
};

SatelliteRenderer::SatelliteRenderer(const World& world, const Appearance& appearance, Sampling sampling)
    : world_(world),
      appearance_(appearance),
      sampling_(sampling),
      shadows_(std::make_unique<Shadows>(world, appearance)) {}

SatelliteRenderer::~SatelliteRenderer() = default;

Rgb SatelliteRenderer::shade(Vec2 p) const {
  const TopSample s = world_.topAt(p);
  float amp = 0.06f;
  switch (s.material) {
    case Material::kGrass:
      amp = 0.16f;
      break;
    case Material::kGround:
      amp = 0.18f;
      break;
    case Material::kTree:
      amp = 0.22f;
      break;
    case Material::kRoad:
    case Material::kParking:
      amp = 0.07f;
      break;
    case Material::kRoof:
      amp = 0.08f;
      break;
    case Material::kWater:
      amp = 0.04f;
      break;
    default:
      break;
  }
  const auto salt = static_cast<std::uint64_t>(s.material) * 7919u + world_.seed() * 104729u;
  const float n =
      static_cast<float>(appearance_.noise) *
      (0.55f * valueNoise(p, 6.0, salt) + 0.3f * valueNoise(p, 1.5, salt + 1) + 0.35f * valueNoise(p, 48.0, salt + 2));
  float k = static_cast<float>(appearance_.brightness) * (1.0f + amp * n);
  const bool shadow = shadows_->shadowed(p, s);
  if (shadow) k *= static_cast<float>(appearance_.shadow_darkness);
  // Shadows are lit by the blue sky: slightly bluer.
  return {s.colour.r * k * appearance_.gain.r, s.colour.g * k * appearance_.gain.g,
          s.colour.b * k * appearance_.gain.b * (shadow ? 1.08f : 1.0f)};
}

namespace {
// The sensor model: 6-tap binomial weights (1 5 10 10 5 1)/32 on the half-pixel sample lattice.
constexpr float kTap[6] = {1.f / 32, 5.f / 32, 10.f / 32, 10.f / 32, 5.f / 32, 1.f / 32};
Rgb taps(const Rgb* s, std::size_t step) {
  Rgb v;
  for (int k = 0; k < 6; ++k) {
    const Rgb& x = s[k * step];
    v = {v.r + kTap[k] * x.r, v.g + kTap[k] * x.g, v.b + kTap[k] * x.b};
  }
  return v;
}
}  // namespace

void SatelliteRenderer::renderInto(const geo::Affine2& wpx_from_pixel, int width, int height, std::uint8_t* rgb,
                                   std::size_t stride, int threads) const {
  const auto store = [](std::uint8_t* px, const Rgb& v) {
    px[0] = toByte(v.r);
    px[1] = toByte(v.g);
    px[2] = toByte(v.b);
  };
  if (sampling_ == Sampling::kPoint) {
    parallelRows(height, threads, [&](int r0, int r1) {
      for (int r = r0; r < r1; ++r) {
        std::uint8_t* row = rgb + static_cast<std::size_t>(r) * stride;
        for (int c = 0; c < width; ++c) store(row + 3 * c, shade(wpx_from_pixel.apply({c + 0.5, r + 0.5})));
      }
    });
    return;
  }
  // Sensor sampling: the world is shaded on the lattice of half-pixel steps whose points sit at
  // pixel coordinates (k + 0.5) / 2, and each pixel is the separable binomial mean of the 6 x 6
  // lattice points around its centre (offsets +-0.25, +-0.75, +-1.25 px). All these coordinates
  // are multiples of 0.25, exact in double, so a pixel's value depends only on its own position
  // on the grid: blocks, bands and tiles on a common grid render bit-identically.
  parallelRows(height, threads, [&](int r0, int r1) {
    constexpr int kBlock = 8;  // output rows per pass
    const int sw = 2 * width + 4;
    std::vector<Rgb> lattice, across;
    for (int b0 = r0; b0 < r1; b0 += kBlock) {
      const int b1 = std::min(r1, b0 + kBlock), sh = 2 * (b1 - b0) + 4;
      lattice.resize(static_cast<std::size_t>(sw) * sh);
      across.resize(static_cast<std::size_t>(width) * sh);
      for (int j = 0; j < sh; ++j) {
        const double y = b0 + (j - 1.5) / 2.0;  // lattice row j of this pass
        Rgb* l = &lattice[static_cast<std::size_t>(j) * sw];
        for (int i = 0; i < sw; ++i) l[i] = shade(wpx_from_pixel.apply({(i - 1.5) / 2.0, y}));
        Rgb* a = &across[static_cast<std::size_t>(j) * width];
        for (int c = 0; c < width; ++c) a[c] = taps(l + 2 * c, 1);
      }
      for (int r = b0; r < b1; ++r) {
        std::uint8_t* row = rgb + static_cast<std::size_t>(r) * stride;
        const Rgb* a = &across[static_cast<std::size_t>(2 * (r - b0)) * width];
        for (int c = 0; c < width; ++c) store(row + 3 * c, taps(a + c, width));
      }
    }
  });
}

cv::Mat SatelliteRenderer::render(const geo::Affine2& wpx_from_pixel, int width, int height, int threads) const {
  cv::Mat img(height, width, CV_8UC3);
  renderInto(wpx_from_pixel, width, height, img.data, img.step, threads);
  return img;
}

GroundRenderer::GroundRenderer(const World& world, const Appearance& appearance, double max_distance_m)
    : world_(world), appearance_(appearance), max_distance_m_(max_distance_m) {}

template <typename RowOf, typename HeightOf>
void GroundRenderer::renderColumn(Vec2 origin, Vec2 dir_wpx, double cam_h, double dist_scale, RowOf row_of,
                                  HeightOf height_of, int rows, cv::Mat& img, int col) const {
  // March outwards; each row of the column is painted by the first (nearest) surface that covers
  // it, which is exact occlusion for a 2.5-D world. dist_scale converts the ray's horizontal
  // distance into the depth used by the projection (cos of the off-axis angle for a pinhole).
  std::vector<char> filled(rows, 0);
  std::vector<Rgb> colour(rows);
  int remaining = rows;
  const double mpw = world_.metresPerWpx();
  const auto paint = [&](double row_a, double row_b, const Rgb& c, double d, bool facade, Vec2 p) {
    // Rows whose centre lies in [min, max).
    const double lo = std::min(row_a, row_b), hi = std::max(row_a, row_b);
    int r0 = static_cast<int>(std::ceil(lo - 0.5)), r1 = static_cast<int>(std::ceil(hi - 0.5));
    r0 = std::max(r0, 0);
    r1 = std::min(r1, rows);
    const float fog = static_cast<float>(1.0 - std::exp(-d / 700.0));
    for (int r = r0; r < r1; ++r) {
      if (filled[r]) continue;
      Rgb v = c;
      if (facade) {
        // Windows: floors every 3.2 m, bays every 3 m along the facade.
        const double z = height_of(r + 0.5, d);
        const double fz = std::fmod(z, 3.2), along = std::fmod(std::abs(p.x + p.y) * mpw * 0.7071, 3.0);
        if (z > 0.6 && fz > 1.0 && fz < 2.4 && along > 0.8 && along < 2.2)
          v = {v.r * 0.42f + 22, v.g * 0.42f + 30, v.b * 0.42f + 44};
      }
      v = {v.r + (196 - v.r) * fog, v.g + (212 - v.g) * fog, v.b + (230 - v.b) * fog};
      colour[r] = v;
      filled[r] = 1;
      --remaining;
    }
  };
  Span spans[6];
  double prev_d = 0.0;
  for (double d = 0.4; d < max_distance_m_ && remaining > 0; d += 0.03 + 0.006 * d) {
    const Vec2 p = origin + (d / mpw) * dir_wpx;
    const double depth = d * dist_scale, prev_depth = prev_d * dist_scale;
    const int n = world_.spansAt(p, spans, 6);
    for (int i = 0; i < n; ++i) {
      const Span& s = spans[i];
      // Near face at this distance.
      paint(row_of(s.top_m, depth), row_of(s.bottom_m, depth), s.side, d, s.building >= 0, p);
      if (s.top_m < cam_h) paint(row_of(s.top_m, depth), row_of(s.top_m, prev_depth), s.top, d, false, p);
      if (s.bottom_m > cam_h) paint(row_of(s.bottom_m, prev_depth), row_of(s.bottom_m, depth), s.side, d, false, p);
    }
    const Rgb g = world_.groundAt(p);
    paint(row_of(0.0, depth), row_of(0.0, prev_depth), g, d, false, p);
    prev_d = d;
  }
  const float br = static_cast<float>(appearance_.brightness);
  for (int r = 0; r < rows; ++r) {
    Rgb v = colour[r];
    if (!filled[r]) {
      // Sky: deeper blue upwards.
      const float t = static_cast<float>(std::clamp((rows / 2.0 - r) / (rows / 2.0), 0.0, 1.0));
      v = {200 - 110 * t, 214 - 80 * t, 232 - 30 * t};
    }
    auto* px = img.ptr<std::uint8_t>(r) + 3 * col;
    px[0] = toByte(v.r * br * appearance_.gain.r);
    px[1] = toByte(v.g * br * appearance_.gain.g);
    px[2] = toByte(v.b * br * appearance_.gain.b);
  }
}

cv::Mat GroundRenderer::renderPanorama(const PanoramaCamera& cam) const {
  if (cam.width <= 0 || cam.height <= 0) throw Error("synth", "panorama size must be positive");
  cv::Mat img(cam.height, cam.width, CV_8UC3);
  const double H = cam.height, hc = cam.height_m;
  const auto row_of = [&](double z, double d) { return (0.5 - std::atan2(z - hc, std::max(d, 1e-6)) / geo::kPi) * H; };
  const auto height_of = [&](double row, double d) { return hc + d * std::tan((0.5 - row / H) * geo::kPi); };
  for (int c = 0; c < cam.width; ++c) {
    const double bearing = ((c + 0.5) / cam.width * 360.0 - 180.0) * geo::kDegToRad;
    renderColumn(cam.position_wpx, {std::sin(bearing), -std::cos(bearing)}, hc, 1.0, row_of, height_of, cam.height, img,
                 c);
  }
  return img;
}

cv::Mat GroundRenderer::renderPinhole(const PinholeCamera& cam) const {
  if (cam.width <= 0 || cam.height <= 0 || !(cam.hfov_deg > 1 && cam.hfov_deg < 170))
    throw Error("synth", "pinhole camera size must be positive and its field of view in (1, 170) deg");
  cv::Mat img(cam.height, cam.width, CV_8UC3);
  const double f = 0.5 * cam.width / std::tan(0.5 * cam.hfov_deg * geo::kDegToRad);
  const double cx = 0.5 * cam.width, cy = 0.5 * cam.height, hc = cam.height_m;
  for (int c = 0; c < cam.width; ++c) {
    const double alpha = std::atan((c + 0.5 - cx) / f);
    const double bearing = cam.heading_deg * geo::kDegToRad + alpha;
    const auto row_of = [&](double z, double depth) { return cy - f * (z - hc) / std::max(depth, 1e-6); };
    const double ca = std::cos(alpha);
    const auto height_of = [&](double row, double d) { return hc + (cy - row) * d * ca / f; };
    renderColumn(cam.position_wpx, {std::sin(bearing), -std::cos(bearing)}, hc, ca, row_of, height_of, cam.height, img,
                 c);
  }
  return img;
}

void writeImage(const std::string& path, const cv::Mat& rgb) {
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<int> params;
  if (path.size() > 4 && (path.substr(path.size() - 4) == ".jpg" || path.substr(path.size() - 5) == ".jpeg"))
    params = {cv::IMWRITE_JPEG_QUALITY, 92};
  else
    params = {cv::IMWRITE_PNG_COMPRESSION, 3};
  bool ok = false;
  try {
    ok = cv::imwrite(path, bgr, params);
  } catch (const cv::Exception& e) {
    throw Error("synth", path + ": cannot write image: " + e.what());
  }
  if (!ok) throw Error("synth", path + ": cannot write image");
}

}  // namespace cvml::synth
