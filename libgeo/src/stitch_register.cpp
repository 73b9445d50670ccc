// cvml-stitch --register: pairwise phase correlation, one robust global least-squares solve.
#include <gdal_priv.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/geo/stitch.hpp"
#include "stitch_internal.hpp"

using nlohmann::json;

namespace cvml::geo {

using detail::decodeTile;
using detail::sameSize;
using detail::TileData;

namespace {

// Output px of each tile's (0,0) corner on the first tile's pixel grid (tile 0 at the origin):
// the frame registration works in. Every tile must be in tile 0's CRS at its pixel size.
std::vector<Vec2> relativeOrigins(const std::vector<StitchTile>& tiles) {
  const auto& a0 = tiles[0].gt.world_from_pixel();
  const Vec2 t0 = tiles[0].gt.worldFromPixel({0, 0});
  std::vector<Vec2> org(tiles.size());
  for (std::size_t i = 0; i < tiles.size(); ++i) {
    const auto& a = tiles[i].gt.world_from_pixel();
    if (!tiles[i].crs->isSame(*tiles[0].crs) || !sameSize(a.a(), a0.a()) || !sameSize(a.e(), a0.e()))
      throw Error("stitch", "--register: tile " + tiles[i].name + " is not in the CRS and pixel size of " +
                                tiles[0].name + " (register tiles of one grid, then reproject the mosaic)");
    const Vec2 p = tiles[i].gt.worldFromPixel({0, 0});
    org[i] = {(p.x - t0.x) / a0.a(), (p.y - t0.y) / a0.e()};
  }
  return org;
}

// The tile's brightness for phase correlation, as float: the mean of its first (up to) three
// bands that are not alpha. Samples that are not data (alpha 0, mask 0, the band's nodata, NaN)
// take the mean of the valid ones, so that nodata never correlates.
cv::Mat greyOf(const StitchTile& t, const TileData& d) {
  cv::Mat raw(d.h, d.w, CV_64FC(d.bands));
  const int type = d.type;
  // GDAL converts the samples to double (exactly for every type up to 32 bits).
  GDALCopyWords64(d.px.data(), static_cast<GDALDataType>(type),
                  GDALGetDataTypeSizeBytes(static_cast<GDALDataType>(type)), raw.ptr<double>(), GDT_Float64,
                  sizeof(double), static_cast<GPtrDiff_t>(d.w) * d.h * d.bands);
  std::vector<int> use;
  for (int b = 0; b < d.bands && use.size() < 3; ++b)
    if (b + 1 != t.format.alpha_band) use.push_back(b);
  cv::Mat g(d.h, d.w, CV_32F);
  cv::Mat ok(d.h, d.w, CV_8U, cv::Scalar(1));
  double sum = 0;
  std::size_t n_ok = 0;
  for (int y = 0; y < d.h; ++y)
    for (int x = 0; x < d.w; ++x) {
      const std::size_t k = static_cast<std::size_t>(y) * d.w + x;
      const double* p = raw.ptr<double>() + k * d.bands;
      bool valid = d.mask.empty() || d.mask[k];
      double v = 0;
      for (int b : use) {
        const auto& nd = t.format.bands[b].nodata;
        if (std::isnan(p[b]) || (nd && p[b] == *nd)) valid = false;
        v += p[b];
      }
      if (valid) {
        g.at<float>(y, x) = static_cast<float>(v / use.size());
        sum += v / use.size();
        ++n_ok;
      } else {
        ok.at<std::uint8_t>(y, x) = 0;
      }
    }
  g.setTo(cv::Scalar(n_ok ? sum / n_ok : 0.0), ok == 0);
  return g;
}

}  // namespace

std::vector<Vec2> registerTiles(const std::vector<StitchTile>& tiles, double prior_px, int threads, json* report,
                                bool chain) {
  struct Pair {
    std::size_t a, b;
    Vec2 d;  // measured c_a - c_b
    double response;
  };
  // Candidate pairs: overlap >= 64 px both ways.
  const std::vector<Vec2> org = relativeOrigins(tiles);
  std::vector<std::pair<std::size_t, std::size_t>> cand;
  for (std::size_t i = 0; i < tiles.size(); ++i)
    for (std::size_t j = i + 1; j < tiles.size(); ++j) {
      const double ox = std::min(org[i].x + tiles[i].width, org[j].x + tiles[j].width) - std::max(org[i].x, org[j].x);
      const double oy = std::min(org[i].y + tiles[i].height, org[j].y + tiles[j].height) - std::max(org[i].y, org[j].y);
      if (ox >= 64 && oy >= 64) cand.push_back({i, j});
    }
  if (chain) {
    // The seed's way: each tile against its predecessor in a serpentine order only.
    std::vector<std::pair<std::size_t, std::size_t>> keep;
    std::vector<std::size_t> order(tiles.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    std::sort(order.begin(), order.end(), [&](auto p, auto q) {
      const long rp = std::lround(org[p].y / 50), rq = std::lround(org[q].y / 50);
      if (rp != rq) return rp < rq;
      return (rp % 2 == 0) ? org[p].x < org[q].x : org[p].x > org[q].x;
    });
    for (std::size_t k = 1; k < order.size(); ++k)
      keep.push_back({std::min(order[k - 1], order[k]), std::max(order[k - 1], order[k])});
    cand = keep;
  }
  std::vector<Pair> pairs(cand.size());
  std::vector<char> ok(cand.size(), 0);
  std::mutex cache_m;
  // Grey tiles, decoded once and dropped after the last pair that needs them (pairs are handed
  // out in order), so memory follows the overlap front, not the tile count. Shared through
  // shared_ptr, not cv::Mat's own reference count: that one lives inside the (uninstrumented)
  // OpenCV library, where ThreadSanitizer cannot see that the last user's release orders the
  // free after every read (bench/tsan.sh reported it as a race).
  std::map<std::size_t, std::shared_ptr<const cv::Mat>> greys;
  std::vector<std::size_t> last_use(tiles.size(), 0);
  for (std::size_t k = 0; k < cand.size(); ++k) last_use[cand[k].first] = last_use[cand[k].second] = k;
  const auto grey = [&](std::size_t i) {
    {
      std::lock_guard<std::mutex> lock(cache_m);
      auto it = greys.find(i);
      if (it != greys.end()) return it->second;
    }
    const auto td = decodeTile(tiles[i]);
    auto g = std::make_shared<const cv::Mat>(greyOf(tiles[i], *td));
    std::lock_guard<std::mutex> lock(cache_m);
    greys[i] = g;
    return g;
  };
  // Pairs in order on the threads; the first error (a tile that cannot be decoded) wins.
  parallelFor(cand.size(), threads, [&](std::size_t k) {
    const auto [i, j] = cand[k];
    // Overlap rectangle in output px, rounded inwards; the same rectangle cut from both tiles.
    const int x0 = static_cast<int>(std::ceil(std::max(org[i].x, org[j].x))) + 2;
    const int y0 = static_cast<int>(std::ceil(std::max(org[i].y, org[j].y))) + 2;
    const int x1 = static_cast<int>(std::floor(std::min(org[i].x + tiles[i].width, org[j].x + tiles[j].width))) - 2;
    const int y1 = static_cast<int>(std::floor(std::min(org[i].y + tiles[i].height, org[j].y + tiles[j].height))) - 2;
    if (x1 - x0 < 48 || y1 - y0 < 48) return;
    const std::shared_ptr<const cv::Mat> gi = grey(i), gj = grey(j);
    const auto cut = [&](const cv::Mat& g, Vec2 o_) {
      // Sub-pixel origins: resample the cut by the fractional offset (bilinear).
      cv::Mat f, out;
      g.convertTo(f, CV_32F);
      const cv::Matx23d m(1, 0, x0 - o_.x, 0, 1, y0 - o_.y);
      cv::warpAffine(f, out, m, cv::Size(x1 - x0, y1 - y0), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                     cv::BORDER_REPLICATE);
      return out;
    };
    const cv::Mat A = cut(*gi, org[i]), B = cut(*gj, org[j]);
    cv::Mat win;
    cv::createHanningWindow(win, A.size(), CV_32F);
    double response = 0;
    const cv::Point2d s = cv::phaseCorrelate(A, B, win, &response);
    // B's content appears moved by s relative to A: s = (-c_j) - (-c_i) = c_i - c_j.
    pairs[k] = {i, j, {s.x, s.y}, response};
    ok[k] = 1;
    std::lock_guard<std::mutex> lock(cache_m);
    for (std::size_t t : {i, j})
      if (last_use[t] == k) greys.erase(t);
  });
  std::vector<Pair> good;
  for (std::size_t k = 0; k < pairs.size(); ++k)
    if (ok[k] && pairs[k].response > 0.02) good.push_back(pairs[k]);

  // Robust least squares: minimise sum_w w_ab |c_a - c_b - d_ab|^2 + sum_i |c_i|^2 / prior^2.
  // Conjugate gradients on the (sparse) normal equations, x and y separately; Huber IRLS.
  const std::size_t n = tiles.size();
  std::vector<Vec2> c(n, {0, 0});
  std::vector<double> w(good.size());
  for (std::size_t k = 0; k < good.size(); ++k) w[k] = std::min(1.0, good[k].response * 4);
  const double lambda = 1.0 / (prior_px * prior_px);
  const auto solve = [&](int axis) {
    std::vector<double> x(n, 0.0), r(n), p(n), ap(n), b(n, 0.0);
    for (std::size_t k = 0; k < good.size(); ++k) {
      const double d = axis == 0 ? good[k].d.x : good[k].d.y;
      b[good[k].a] += w[k] * d;
      b[good[k].b] -= w[k] * d;
    }
    const auto mul = [&](const std::vector<double>& v, std::vector<double>& out) {
      for (std::size_t i = 0; i < n; ++i) out[i] = lambda * v[i];
      for (std::size_t k = 0; k < good.size(); ++k) {
        const double diff = w[k] * (v[good[k].a] - v[good[k].b]);
        out[good[k].a] += diff;
        out[good[k].b] -= diff;
      }
    };
    for (std::size_t i = 0; i < n; ++i) x[i] = axis == 0 ? c[i].x : c[i].y;
    mul(x, ap);
    double rr = 0;
    for (std::size_t i = 0; i < n; ++i) {
      r[i] = b[i] - ap[i];
      p[i] = r[i];
      rr += r[i] * r[i];
    }
    for (int it = 0; it < 2000 && rr > 1e-20; ++it) {
      mul(p, ap);
      double pap = 0;
      for (std::size_t i = 0; i < n; ++i) pap += p[i] * ap[i];
      const double alpha = rr / pap;
      double rr2 = 0;
      for (std::size_t i = 0; i < n; ++i) {
        x[i] += alpha * p[i];
        r[i] -= alpha * ap[i];
        rr2 += r[i] * r[i];
      }
      for (std::size_t i = 0; i < n; ++i) p[i] = r[i] + rr2 / rr * p[i];
      rr = rr2;
    }
    for (std::size_t i = 0; i < n; ++i) (axis == 0 ? c[i].x : c[i].y) = x[i];
  };
  std::vector<double> base_w = w;
  for (int irls = 0; irls < 6; ++irls) {
    solve(0);
    solve(1);
    for (std::size_t k = 0; k < good.size(); ++k) {
      const double res =
          std::hypot(c[good[k].a].x - c[good[k].b].x - good[k].d.x, c[good[k].a].y - c[good[k].b].y - good[k].d.y);
      w[k] = base_w[k] * (res <= 1.0 ? 1.0 : 1.0 / res);  // Huber, delta = 1 px
    }
  }
  // The gauge: a common translation of all tiles is not observable, and the prior (mean correction
  // near zero) would move every tile by a share of one tile's misplacement -- the whole mosaic by
  // 0.1-0.3 px, and its border into holes. Anchor instead to the tiles that agree with their
  // nominal position: subtract the median correction (per axis) of the registered tiles.
  std::vector<char> linked(n, 0);
  for (const auto& pr : good) linked[pr.a] = linked[pr.b] = 1;
  std::vector<double> cx, cy;
  for (std::size_t i = 0; i < n; ++i)
    if (linked[i]) {
      cx.push_back(c[i].x);
      cy.push_back(c[i].y);
    }
  if (!cx.empty()) {
    const auto median = [](std::vector<double> v) {
      std::sort(v.begin(), v.end());
      return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
    };
    const Vec2 m{median(cx), median(cy)};
    for (std::size_t i = 0; i < n; ++i)
      if (linked[i]) c[i] = c[i] - m;
  }
  // Tiles no pair links keep their nominal place: say so (registration needs >= 64 px of overlap).
  std::vector<std::string> alone;
  for (std::size_t i = 0; i < n; ++i)
    if (!linked[i]) alone.push_back(tiles[i].name);
  if (!alone.empty() && n > 1)
    log::warn(
        "stitch: --register: {} of {} tiles overlap no neighbour by >= 64 x 64 px with enough texture (e.g. {}): they "
        "keep "
        "their nominal position",
        alone.size(), n, alone.front());
  if (report) {
    std::vector<double> res;
    for (const auto& pr : good)
      res.push_back(std::hypot(c[pr.a].x - c[pr.b].x - pr.d.x, c[pr.a].y - c[pr.b].y - pr.d.y));
    std::sort(res.begin(), res.end());
    json corr = json::array();
    for (std::size_t i = 0; i < n; ++i) corr.push_back({{"tile", tiles[i].name}, {"dx_px", c[i].x}, {"dy_px", c[i].y}});
    (*report) = {{"method", chain ? "serpentine chain" : "all overlapping pairs, robust global least squares"},
                 {"pairs_candidate", cand.size()},
                 {"pairs_used", good.size()},
                 {"prior_px", prior_px},
                 {"residual_median_px", res.empty() ? 0.0 : res[res.size() / 2]},
                 {"residual_max_px", res.empty() ? 0.0 : res.back()},
                 {"corrections", corr},
                 {"unregistered_tiles", alone},
                 {"minimum_overlap_px", 64}};
  }
  return c;
}

}  // namespace cvml::geo
