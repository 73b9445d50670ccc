// cvml-stitch: the output grid, tile placement, the streamed mosaic, --gcp, the report.
#include "cvml/geo/stitch.hpp"

#include <gdal_priv.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <functional>
#include <limits>
#include <list>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <unordered_map>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/report.hpp"
#include "cvml/common/text.hpp"
#include "cvml/geo/control_points.hpp"
#include "cvml/geo/crs.hpp"
#include "cvml/geo/gdal_support.hpp"
#include "cvml/geo/geodesic.hpp"
#include "cvml/geo/web_mercator.hpp"
#include "stitch_internal.hpp"
#include "tile_warp.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace cvml::geo {

using detail::Opened;
using detail::sameSize;
using detail::TileData;

namespace detail {

std::shared_ptr<TileData> decodeTile(const StitchTile& t, GDALDataType type) {
  Opened f;
  clearGdalError();
  f.ds = static_cast<GDALDataset*>(
      GDALOpenEx(t.path.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY, nullptr, nullptr, nullptr));
  if (!f.ds) throwGdalError("stitch", "tile " + t.name + ": cannot read");
  auto d = std::make_shared<TileData>();
  d->w = t.width;
  d->h = t.height;
  d->type = type == GDT_Unknown ? t.format.type : static_cast<int>(type);
  d->bands = t.format.count();
  if (f.ds->GetRasterCount() != d->bands)
    throw Error("stitch", "tile " + t.name + ": band count changed since it was listed");
  const auto sample = static_cast<GSpacing>(GDALGetDataTypeSizeBytes(static_cast<GDALDataType>(d->type)));
  const std::size_t n = static_cast<std::size_t>(d->w) * d->h;
  d->px.resize(n * d->bands * sample);
  clearGdalError();
  if (f.ds->RasterIO(GF_Read, t.crop_x, t.crop_y, d->w, d->h, d->px.data(), d->w, d->h,
                     static_cast<GDALDataType>(d->type), d->bands, nullptr, sample * d->bands, sample * d->bands * d->w,
                     sample, nullptr) != CE_None)
    throwGdalError("stitch", "tile " + t.name + ": cannot decode");
  if (t.format.alpha_band || t.mask_band) {
    // Alpha > 0 (read as Float32: any type's alpha keeps its sign), or the mask band's bytes.
    d->mask.resize(n);
    GDALRasterBand* band =
        t.format.alpha_band ? f.ds->GetRasterBand(t.format.alpha_band) : f.ds->GetRasterBand(1)->GetMaskBand();
    CPLErr err;
    if (t.format.alpha_band) {
      std::vector<float> alpha(n);
      err =
          band->RasterIO(GF_Read, t.crop_x, t.crop_y, d->w, d->h, alpha.data(), d->w, d->h, GDT_Float32, 0, 0, nullptr);
      for (std::size_t k = 0; k < n; ++k) d->mask[k] = alpha[k] > 0 ? 255 : 0;
    } else {
      err =
          band->RasterIO(GF_Read, t.crop_x, t.crop_y, d->w, d->h, d->mask.data(), d->w, d->h, GDT_Byte, 0, 0, nullptr);
    }
    if (err != CE_None) throwGdalError("stitch", "tile " + t.name + ": cannot decode its alpha or mask band");
  }
  return d;
}

double convertedTo(double v, GDALDataType type) {
  if (GDALDataTypeIsFloating(type)) return type == GDT_Float32 ? static_cast<double>(static_cast<float>(v)) : v;
  if (std::isnan(v)) return 0;
  double lo = 0, hi = 0;
  switch (type) {
    case GDT_Byte:
      lo = 0, hi = 255;
      break;
    case GDT_UInt16:
      lo = 0, hi = 65535;
      break;
    case GDT_Int16:
      lo = -32768, hi = 32767;
      break;
    case GDT_UInt32:
      lo = 0, hi = 4294967295.0;
      break;
    case GDT_Int32:
      lo = -2147483648.0, hi = 2147483647.0;
      break;
    case GDT_UInt64:
      lo = 0, hi = 18446744073709551615.0;
      break;
    case GDT_Int64:
      lo = -9223372036854775808.0, hi = 9223372036854775807.0;
      break;
    default:
      return v;
  }
  return std::clamp(std::round(v), lo, hi);
}

bool representable(double v, GDALDataType type) {
  if (GDALDataTypeIsFloating(type))
    return std::isnan(v) || (std::isfinite(v) ? type == GDT_Float64 || std::abs(v) <= 3.4028234663852886e38 : true);
  return !std::isnan(v) && convertedTo(v, type) == v;
}

}  // namespace detail

namespace {

using detail::decodeTile;

class TileCache {
 public:
  // Tiles decode into samples of `type` (the mosaic's).
  TileCache(const std::vector<StitchTile>& tiles, const StitchOptions& o, GDALDataType type)
      : tiles_(tiles), o_(o), type_(type) {}
  // nullptr when the tile is bad and --skip-bad is on.
  std::shared_ptr<const TileData> get(std::size_t i) {
    {
      std::lock_guard<std::mutex> lock(m_);
      if (bad_.count(i)) return nullptr;
      auto it = map_.find(i);
      if (it != map_.end()) {
        lru_.splice(lru_.begin(), lru_, it->second.second);
        return it->second.first;
      }
    }
    {
      // One decode per tile at a time: a thread that needs a tile another is decoding waits for it
      // (strips decoded side by side need the same row of tiles).
      std::unique_lock<std::mutex> lock(m_);
      while (decoding_.count(i)) done_.wait(lock);
      if (bad_.count(i)) return nullptr;
      auto it = map_.find(i);
      if (it != map_.end()) {
        lru_.splice(lru_.begin(), lru_, it->second.second);
        return it->second.first;
      }
      decoding_.insert(i);
    }
    struct Done {
      TileCache* c;
      std::size_t i;
      ~Done() {
        {
          std::lock_guard<std::mutex> lock(c->m_);
          c->decoding_.erase(i);
        }
        c->done_.notify_all();
      }
    } done{this, i};
    std::shared_ptr<TileData> d;
    try {
      d = decodeTile(tiles_[i], type_);
    } catch (const Error& e) {
      if (!o_.skip_bad) throw;
      std::lock_guard<std::mutex> lock(m_);
      bad_.emplace(i, e.what());
      log::warn("{} (skipped)", e.what());
      return nullptr;
    }
    std::lock_guard<std::mutex> lock(m_);
    ++decodes_;
    auto it = map_.find(i);
    if (it != map_.end()) return it->second.first;
    lru_.push_front(i);
    map_.emplace(i, std::make_pair(d, lru_.begin()));
    bytes_ += d->bytes();
    while (bytes_ > o_.max_memory && lru_.size() > 1) {
      const std::size_t old = lru_.back();
      lru_.pop_back();
      auto v = map_.find(old);
      bytes_ -= v->second.first->bytes();
      map_.erase(v);
    }
    return d;
  }
  // Drops tiles that end above `row` (output px): strips go top to bottom, they are done.
  void evictAbove(double row, const std::vector<double>& bottom) {
    std::lock_guard<std::mutex> lock(m_);
    for (auto it = lru_.begin(); it != lru_.end();) {
      if (bottom[*it] <= row) {
        auto v = map_.find(*it);
        bytes_ -= v->second.first->bytes();
        map_.erase(v);
        it = lru_.erase(it);
      } else {
        ++it;
      }
    }
  }
  std::map<std::size_t, std::string> bad() {
    std::lock_guard<std::mutex> lock(m_);
    return bad_;
  }
  std::size_t decodes() const { return decodes_; }

 private:
  const std::vector<StitchTile>& tiles_;
  const StitchOptions& o_;
  GDALDataType type_;
  std::mutex m_;
  std::list<std::size_t> lru_;
  std::unordered_map<std::size_t, std::pair<std::shared_ptr<TileData>, std::list<std::size_t>::iterator>> map_;
  std::map<std::size_t, std::string> bad_;
  std::set<std::size_t> decoding_;
  std::condition_variable done_;
  std::size_t bytes_ = 0;
  std::size_t decodes_ = 0;
};

// Where each tile goes on the output grid and how its pixels get there.
struct Placement {
  enum Kind { kCopy, kShift, kWarp } kind = kCopy;
  Vec2 origin;                                        // kCopy/kShift: output px of the tile's (0,0) corner
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;                 // footprint in output px, clipped to the grid (may be empty)
  double xscale = 0, yscale = 0;                      // kWarp: the warp kernel's scale (output px per source px)
  std::array<bool, 4> seams{true, true, true, true};  // kWarp: left, top, right, bottom edge has a neighbour beyond it
  double margin = 0;                                  // kWarp: source px near the tile's edge that the kernel
                                                      // would need pixels beyond it for
  static const char* name(Kind k) { return k == kCopy ? "copy" : k == kShift ? "shift" : "warp"; }
};

struct Plan {
  std::shared_ptr<const Crs> crs;
  double x0 = 0, y0 = 0, res_x = 0, res_y = 0;  // top-left corner; pixel sizes (> 0)
  int width = 0, height = 0;
  std::vector<char> direct;  // tile already in crs at (res_x, res_y)
  // gdalwarp's footprint and pixel size for each tile in another CRS (computed first: the grid
  // needs them); placeTiles adds them for the other tiles it warps.
  std::vector<std::optional<detail::WarpSuggestion>> suggestion;
  GDALResampleAlg alg = GRA_Bilinear;
  std::vector<Placement> placed;
  GeoTransform gt() const { return GeoTransform::northUp(x0, y0, res_x, res_y); }
};

// How far from an integer an offset of `px` pixels may be and still lie on the grid: 1e-6 px, plus
// the drift that sameSize()'s 1e-9 relative tolerance on pixel sizes allows over |px| pixels. A
// georeference printed in decimal (GDAL's world files carry 10 decimals: 0.1492910709 for
// 0.14929107086948...) puts a tile 7000 px away 1.4e-6 px off its integer position; it is still
// on the grid, copied, not shifted by a bilinear 1e-6 px (which left the last row and column of a
// mosaic of such tiles empty).
double gridTolerancePx(double px) {
  return 1e-6 + 1e-9 * std::abs(px);
}

std::string gigapixels(double px) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3g", px / 1e9);
  return b;
}

// Tiles of one source grid (CRS and the linear part of world_from_pixel: pixel size and any
// rotation): what gdalwarp would see as one uncut image. Boxes are in the first member's pixel
// frame (x right, y down), where every member is an axis-aligned rectangle.
struct SourceGrid {
  const Crs* crs = nullptr;
  Affine2 ref;                                              // the first member's world_from_pixel
  double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;  // union
  std::vector<std::size_t> members;
  std::vector<std::array<double, 4>> boxes;  // per member: x0, y0, x1, y1
  int width() const { return static_cast<int>(std::min(2e9, std::round(x1 - x0))); }
  int height() const { return static_cast<int>(std::min(2e9, std::round(y1 - y0))); }
  GeoTransform gt() const { return GeoTransform(ref * Affine2::translation(x0, y0)); }
};

std::vector<SourceGrid> sourceGrids(const std::vector<StitchTile>& tiles,
                                    const std::function<bool(std::size_t)>& take) {
  std::vector<SourceGrid> grids;
  const auto same_linear = [](const Affine2& p, const Affine2& q) {
    const double scale = std::max({std::abs(q.a()), std::abs(q.b()), std::abs(q.d()), std::abs(q.e())});
    return std::abs(p.a() - q.a()) <= 1e-9 * scale && std::abs(p.b() - q.b()) <= 1e-9 * scale &&
           std::abs(p.d() - q.d()) <= 1e-9 * scale && std::abs(p.e() - q.e()) <= 1e-9 * scale;
  };
  for (std::size_t i = 0; i < tiles.size(); ++i) {
    if (!take(i)) continue;
    const Affine2& a = tiles[i].gt.world_from_pixel();
    SourceGrid* g = nullptr;
    for (auto& x : grids)
      if (x.crs == tiles[i].crs.get() && same_linear(a, x.ref)) g = &x;
    if (!g) {
      grids.push_back({});
      g = &grids.back();
      g->crs = tiles[i].crs.get();
      g->ref = a;
    }
    const Affine2 to_ref = g->ref.inverse() * a;
    const Vec2 p = to_ref.apply({0, 0}), q = to_ref.apply({double(tiles[i].width), double(tiles[i].height)});
    const std::array<double, 4> box{std::min(p.x, q.x), std::min(p.y, q.y), std::max(p.x, q.x), std::max(p.y, q.y)};
    g->x0 = std::min(g->x0, box[0]);
    g->y0 = std::min(g->y0, box[1]);
    g->x1 = std::max(g->x1, box[2]);
    g->y1 = std::max(g->y1, box[3]);
    g->members.push_back(i);
    g->boxes.push_back(box);
  }
  return grids;
}

Plan planGrid(const std::vector<StitchTile>& tiles, const StitchOptions& o) {
  Plan plan;
  if (!o.dst_crs.empty()) {
    plan.crs = std::make_shared<const Crs>(Crs::fromUserInput(o.dst_crs));
  } else {
    plan.crs = tiles[0].crs;
    for (const auto& t : tiles)
      if (t.crs != tiles[0].crs)
        throw Error("stitch", "tile " + t.name + ": CRS " + t.crs->name() + " differs from " + tiles[0].crs->name() +
                                  " of " + tiles[0].name + ": give --dst-crs to reproject all tiles onto one grid");
  }
  if (!o.resample.empty()) plan.alg = detail::resampleAlgorithm(o.resample);
  const std::size_t n = tiles.size();
  std::vector<char> same(n);
  std::map<const Crs*, bool> same_of;
  for (std::size_t i = 0; i < n; ++i) {
    auto it = same_of.find(tiles[i].crs.get());
    if (it == same_of.end()) it = same_of.emplace(tiles[i].crs.get(), tiles[i].crs->isSame(*plan.crs)).first;
    // A rotated tile is never on a north-up grid: it is warped, even within its own CRS.
    const Affine2& a = tiles[i].gt.world_from_pixel();
    same[i] = it->second && a.b() == 0 && a.d() == 0;
  }
  plan.suggestion.resize(n);
  for (std::size_t i = 0; i < n; ++i)
    if (!same[i])
      plan.suggestion[i] = detail::suggestWarp(tiles[i].width, tiles[i].height, tiles[i].gt, *tiles[i].crs, *plan.crs);
  // gdalwarp's suggestion for each source grid as a whole (GDALSuggestedWarpOutput2 of the uncut
  // image): the default pixel size and bounds of a reprojected mosaic, as gdalwarp would choose them.
  std::vector<detail::WarpSuggestion> whole;
  for (const SourceGrid& g : sourceGrids(tiles, [&](std::size_t i) { return !same[i]; }))
    whole.push_back(detail::suggestWarp(g.width(), g.height(), g.gt(), *g.crs, *plan.crs));
  // Pixel size.
  const auto own = [&](std::size_t i) {
    const auto& a = tiles[i].gt.world_from_pixel();
    return std::array<double, 2>{a.a(), -a.e()};
  };
  if (o.tr) {
    plan.res_x = (*o.tr)[0];
    plan.res_y = (*o.tr)[1];
  } else {
    // The finest of the tiles already in the output CRS; only when there are none, the finest of
    // gdalwarp's suggestions for the reprojected source grids.
    const bool any_same = std::any_of(same.begin(), same.end(), [](char c) { return c != 0; });
    plan.res_x = plan.res_y = 1e300;
    if (!any_same)
      for (const auto& s : whole) plan.res_x = plan.res_y = std::min(plan.res_x, s.resolution);
    for (std::size_t i = 0; i < n; ++i) {
      if (!same[i]) continue;
      const auto r = own(i);
      if (same[i] && same[0] && o.resample.empty()) {
        const auto r0 = own(0);
        if (!sameSize(r[0], r0[0]) || !sameSize(r[1], r0[1]))
          throw Error("stitch", "tile " + tiles[i].name + ": pixel size " + formatDouble(r[0]) + " x " +
                                    formatDouble(r[1]) + " differs from " + formatDouble(r0[0]) + " x " +
                                    formatDouble(r0[1]) + " of " + tiles[0].name +
                                    ": give --resample METHOD (and --tr) to resample onto one grid");
      }
      plan.res_x = std::min(plan.res_x, r[0]);
      plan.res_y = std::min(plan.res_y, r[1]);
    }
  }
  plan.direct.resize(n);
  for (std::size_t i = 0; i < n; ++i)
    plan.direct[i] = same[i] && sameSize(own(i)[0], plan.res_x) && sameSize(own(i)[1], plan.res_y);
  // Bounds: union of the footprints, cut to --bbox.
  double minx = 1e300, maxx = -1e300, miny = 1e300, maxy = -1e300;
  for (std::size_t i = 0; i < n; ++i) {
    if (same[i]) {
      const Vec2 tl = tiles[i].gt.worldFromPixel({0, 0});
      const Vec2 br = tiles[i].gt.worldFromPixel({double(tiles[i].width), double(tiles[i].height)});
      minx = std::min(minx, tl.x);
      maxx = std::max(maxx, br.x);
      maxy = std::max(maxy, tl.y);
      miny = std::min(miny, br.y);
    }
  }
  for (const auto& s : whole) {
    minx = std::min(minx, s.min_x);
    maxx = std::max(maxx, s.max_x);
    miny = std::min(miny, s.min_y);
    maxy = std::max(maxy, s.max_y);
  }
  if (o.bbox && o.tr) {  // exactly the asked-for grid, as gdalwarp -te -tr
    if (minx >= (*o.bbox)[2] || maxx <= (*o.bbox)[0] || miny >= (*o.bbox)[3] || maxy <= (*o.bbox)[1])
      throw Error("stitch", "--bbox does not meet the tiles");
    minx = (*o.bbox)[0];
    miny = (*o.bbox)[1];
    maxx = (*o.bbox)[2];
    maxy = (*o.bbox)[3];
  } else if (o.bbox) {
    minx = std::max(minx, (*o.bbox)[0]);
    miny = std::max(miny, (*o.bbox)[1]);
    maxx = std::min(maxx, (*o.bbox)[2]);
    maxy = std::min(maxy, (*o.bbox)[3]);
    if (minx >= maxx || miny >= maxy) throw Error("stitch", "--bbox does not meet the tiles");
  }
  if (plan.direct[0] && !(o.bbox && o.tr)) {
    // On the first tile's pixel grid: aligned tiles are copied, never resampled. (Tolerance
    // gridTolerancePx, as for "integer" placements: georeferences printed in decimal are not exact.)
    const Vec2 t0 = tiles[0].gt.worldFromPixel({0, 0});
    const double kx = (minx - t0.x) / plan.res_x, ky = (t0.y - maxy) / plan.res_y;
    plan.x0 = t0.x + std::floor(kx + gridTolerancePx(kx)) * plan.res_x;
    plan.y0 = t0.y - std::floor(ky + gridTolerancePx(ky)) * plan.res_y;
  } else {
    plan.x0 = minx;
    plan.y0 = maxy;
  }
  const double wx = (maxx - plan.x0) / plan.res_x, hy = (plan.y0 - miny) / plan.res_y;
  // With --bbox and --tr, gdalwarp's -te/-tr rule: the nearest whole number of pixels (the extent
  // is then not exactly the asked-for one); otherwise every tile fits.
  const bool te_tr = o.bbox && o.tr;
  const double w = te_tr ? std::floor(wx + 0.5) : std::ceil(wx - gridTolerancePx(wx));
  const double h = te_tr ? std::floor(hy + 0.5) : std::ceil(hy - gridTolerancePx(hy));
  if (!(w >= 1 && h >= 1) || w > 4e9 || h > 4e9 || w > std::numeric_limits<int>::max() ||
      h > std::numeric_limits<int>::max())
    throw Error("stitch", "output grid of " + formatDouble(w) + " x " + formatDouble(h) +
                              " px is not possible (check --tr and --bbox)");
  if (w * h > o.max_pixels)
    throw Error("stitch", "output grid of " + formatDouble(w) + " x " + formatDouble(h) + " px (" + gigapixels(w * h) +
                              " gigapixels) is more than --max-pixels " + formatDouble(o.max_pixels) +
                              ": check the tiles' georeference, --dst-crs and --tr, or raise --max-pixels");
  plan.width = static_cast<int>(w);
  plan.height = static_cast<int>(h);
  return plan;
}

// Fills plan.placed; corrections (output px) move direct tiles.
void placeTiles(Plan& plan, const std::vector<StitchTile>& tiles, const std::vector<Vec2>& corr, const StitchOptions& o,
                bool palette) {
  plan.placed.assign(tiles.size(), {});
  // A sub-pixel shift is bilinear; a palette's indices go through the warper as nearest neighbour.
  const bool shift_ok = !palette && (o.resample.empty() || o.resample == "bilinear");
  const auto clip = [&](Placement& p, double x0, double y0, double x1, double y1) {
    p.x0 = std::clamp(static_cast<int>(std::floor(x0)), 0, plan.width);
    p.y0 = std::clamp(static_cast<int>(std::floor(y0)), 0, plan.height);
    p.x1 = std::clamp(static_cast<int>(std::ceil(x1)), p.x0, plan.width);
    p.y1 = std::clamp(static_cast<int>(std::ceil(y1)), p.y0, plan.height);
  };
  for (std::size_t i = 0; i < tiles.size(); ++i) {
    Placement& p = plan.placed[i];
    const StitchTile& t = tiles[i];
    if (plan.direct[i]) {
      const Vec2 tl = t.gt.worldFromPixel({0, 0});
      const Vec2 q = Vec2{(tl.x - plan.x0) / plan.res_x, (plan.y0 - tl.y) / plan.res_y} + corr[i];
      const bool integer = std::abs(q.x - std::round(q.x)) <= gridTolerancePx(q.x) &&
                           std::abs(q.y - std::round(q.y)) <= gridTolerancePx(q.y);
      if (integer || (shift_ok && t.width >= 2 && t.height >= 2)) {
        p.kind = integer ? Placement::kCopy : Placement::kShift;
        p.origin = integer ? Vec2{std::round(q.x), std::round(q.y)} : q;
        clip(p, p.origin.x, p.origin.y, p.origin.x + t.width, p.origin.y + t.height);
        continue;
      }
    }
    p.kind = Placement::kWarp;
    if (!plan.suggestion[i]) plan.suggestion[i] = detail::suggestWarp(t.width, t.height, t.gt, *t.crs, *plan.crs);
    const detail::WarpSuggestion& s = *plan.suggestion[i];
    clip(p, (s.min_x - plan.x0) / plan.res_x - 2, (plan.y0 - s.max_y) / plan.res_y - 2,
         (s.max_x - plan.x0) / plan.res_x + 2, (plan.y0 - s.min_y) / plan.res_y + 2);
    // The kernel widens with down-sampling (output px larger than the tile's), as in GDAL's warper.
    const double scale = std::max({1.0, plan.res_x / s.resolution, plan.res_y / s.resolution});
    p.margin = detail::kernelRadius(plan.alg) * scale + 1.0;
  }
  // The warp kernel's scale (how far its footprint widens when down-sampling). GDAL derives it per
  // warped window from the window's size over its source window's, so a tile warped into a strip's
  // part of its footprint would get another scale than the whole image does -- and other pixels
  // (up to 23 DN at 1.28x down-sampling). Every tile of one source grid (CRS and pixel size) gets
  // the scale gdalwarp computes for the whole of that grid instead: the output px its footprint
  // touches over its size in source px, with GDAL's rounding of near-integer reciprocals.
  for (const SourceGrid& g :
       sourceGrids(tiles, [&](std::size_t i) { return plan.placed[i].kind == Placement::kWarp; })) {
    const double w = g.width(), h = g.height();
    const detail::WarpSuggestion s = detail::suggestWarp(g.width(), g.height(), g.gt(), *g.crs, *plan.crs);
    const auto rounded = [](double sc) {
      if (sc < 1.0) {
        const double r = 1.0 / sc;
        if (std::abs(r - std::round(r)) < 0.05) return 1.0 / std::round(r);
      }
      return sc;
    };
    // gdalwarp's whole-image scale: the output px the source's footprint touches (whole pixels:
    // GDAL sizes the window in them) over the source px inside the grid.
    const auto axis = [&](double lo, double hi, double origin, double res, int size, double src_px) {
      const double a = std::clamp((lo - origin) / res, 0.0, double(size)),
                   b = std::clamp((hi - origin) / res, 0.0, double(size));
      const double touched = std::ceil(b - 1e-9) - std::floor(a + 1e-9);
      const double inside = src_px * (b - a) / ((hi - lo) / res);
      return touched > 0 && inside > 0 ? rounded(touched / inside) : 0.0;
    };
    // (A rotated grid's footprint box is larger than its image: the window ratio overstates the
    // scale -- gdalwarp itself splits such a warp into chunks of other ratios. There GDAL's own
    // per-window scale is kept.)
    const bool rotated = g.ref.b() != 0 || g.ref.d() != 0;
    const double xscale = rotated ? 0.0 : axis(s.min_x, s.max_x, plan.x0, plan.res_x, plan.width, w);
    const double yscale = rotated ? 0.0 : axis(plan.y0 - s.max_y, plan.y0 - s.min_y, 0.0, plan.res_y, plan.height, h);
    log::debug("stitch: warp scale {} x {} for a {} x {} px source grid", xscale, yscale, w, h);
    const std::vector<std::size_t>& members = g.members;
    for (std::size_t i : members) {
      plan.placed[i].xscale = xscale;
      plan.placed[i].yscale = yscale;
    }
    // A tile edge is a seam when another tile of the grid reaches beyond it (and overlaps the
    // tile along it); the others are the mosaic's border, where the whole image's kernel is as
    // short as the tile's, so feathering must not discount the pixels there. (Pixel frame: the
    // top edge is the smaller y.)
    for (std::size_t m = 0; m < members.size(); ++m) {
      const auto& bi = g.boxes[m];
      std::array<bool, 4> seam{false, false, false, false};
      for (std::size_t n2 = 0; n2 < members.size(); ++n2) {
        if (n2 == m) continue;
        const auto& bj = g.boxes[n2];
        const bool ov_y = bj[1] < bi[3] && bj[3] > bi[1], ov_x = bj[0] < bi[2] && bj[2] > bi[0];
        if (ov_y && bj[0] < bi[0] - 0.5 && bj[2] > bi[0]) seam[0] = true;  // left
        if (ov_x && bj[1] < bi[1] - 0.5 && bj[3] > bi[1]) seam[1] = true;  // top
        if (ov_y && bj[2] > bi[2] + 0.5 && bj[0] < bi[2]) seam[2] = true;  // right
        if (ov_x && bj[3] > bi[3] + 0.5 && bj[1] < bi[3]) seam[3] = true;  // bottom
      }
      plan.placed[members[m]].seams = seam;
    }
  }
}

// What the mosaic is made of, from the tiles and the options (see stitch.hpp, "Samples").
struct Mosaic {
  RasterFormat format;  // written
  GDALDataType type = GDT_Byte;
  enum Holes { kMaskBand, kAlpha, kNodata } holes = kMaskBand;
  std::vector<double> dst_nodata;                              // per band (kNodata)
  std::vector<std::vector<std::optional<double>>> src_nodata;  // per tile, per band, in `type`
  bool palette() const { return !format.palette.empty(); }
};

Mosaic mosaicOf(const std::vector<StitchTile>& tiles, const StitchOptions& o) {
  Mosaic m;
  const StitchTile& t0 = tiles[0];
  m.type = o.output_type.empty() ? static_cast<GDALDataType>(t0.format.type)
                                 : static_cast<GDALDataType>(dataTypeFromName(o.output_type, "stitch"));
  for (const StitchTile& t : tiles) {
    const auto differ = [&](const std::string& what, const std::string& a, const std::string& b) {
      return Error("stitch", "tile " + t.name + ": " + what + " " + a + " differs from " + b + " of " + t0.name +
                                 (what == "data type" ? " (give --ot TYPE to convert all tiles to one)" : ""));
    };
    if (o.output_type.empty() && t.format.type != t0.format.type)
      throw differ("data type", t.format.typeName(), t0.format.typeName());
    if (t.format.count() != t0.format.count())
      throw differ("band count", std::to_string(t.format.count()), std::to_string(t0.format.count()));
    if (t.format.alpha_band != t0.format.alpha_band)
      throw differ("alpha band", std::to_string(t.format.alpha_band), std::to_string(t0.format.alpha_band));
    if (t.format.palette != t0.format.palette)
      throw differ("palette",
                   t.format.palette.empty() ? "(none)" : std::to_string(t.format.palette.size()) + " entries",
                   t0.format.palette.empty() ? "(none)" : std::to_string(t0.format.palette.size()) + " entries");
  }
  m.format = t0.format;
  m.format.type = static_cast<int>(m.type);
  const int nb = m.format.count();
  bool any_nodata = false;
  m.src_nodata.resize(tiles.size());
  for (std::size_t i = 0; i < tiles.size(); ++i)
    for (const BandFormat& b : tiles[i].format.bands) {
      m.src_nodata[i].push_back(b.nodata ? std::optional<double>(detail::convertedTo(*b.nodata, m.type))
                                         : std::nullopt);
      any_nodata = any_nodata || b.nodata.has_value();
    }
  if (m.format.alpha_band) {
    m.holes = Mosaic::kAlpha;
    if (o.dst_nodata)
      throw Error("stitch", "--dst-nodata: the tiles have an alpha band, which marks what is not covered");
  } else if (any_nodata || o.dst_nodata) {
    m.holes = Mosaic::kNodata;
    // --dst-nodata, else the first tile's own value as its file says it (converted by --ot).
    std::optional<double> v = o.dst_nodata;
    for (std::size_t i = 0; i < tiles.size() && !v; ++i)
      for (const BandFormat& b : tiles[i].format.bands)
        if (!v && b.nodata)
          v = static_cast<GDALDataType>(tiles[i].format.type) == m.type ? *b.nodata
                                                                        : detail::convertedTo(*b.nodata, m.type);
    if (!detail::representable(*v, m.type))
      throw Error("stitch", "--dst-nodata " + formatDouble(*v) + " is not a " + m.format.typeName() + " value");
    m.dst_nodata.assign(nb, *v);
  }
  for (int b = 0; b < nb; ++b)
    m.format.bands[b].nodata = m.holes == Mosaic::kNodata ? std::optional<double>(m.dst_nodata[b]) : std::nullopt;
  if (m.palette() && o.blend == BlendMode::kFeather)
    throw Error("stitch",
                "tile " + t0.name + " has a palette: its indices cannot be feathered (give --blend last or first)");
  if (m.palette() && !o.resample.empty() && o.resample != "near")
    throw Error("stitch", "tile " + t0.name + " has a palette: its indices can only be resampled with --resample near");
  return m;
}

// `v` as a sample of T: rounded to nearest and clamped for integers (GDAL's conversion).
template <class T>
T sampleOf(double v) {
  if constexpr (std::is_integral_v<T>) {
    v = std::round(v);
    if (!(v > static_cast<double>(std::numeric_limits<T>::lowest()))) return std::numeric_limits<T>::lowest();
    if (v >= static_cast<double>(std::numeric_limits<T>::max())) return std::numeric_limits<T>::max();
    return static_cast<T>(v);
  } else {
    return static_cast<T>(v);
  }
}

// A sample that is no data: its band's nodata (already in T), or NaN.
template <class T>
bool isNodata(T v, const std::optional<double>& nodata) {
  if constexpr (std::is_floating_point_v<T>) {
    if (std::isnan(v)) return true;
    if (nodata && std::isnan(*nodata)) return false;
  }
  return nodata && v == static_cast<T>(*nodata);
}

// Everything a strip needs.
struct StripJob {
  const Plan& plan;
  const std::vector<StitchTile>& tiles;
  const StitchOptions& o;
  const Mosaic& m;
  TileCache& cache;
  int strip;  // rows per strip
};

// Renders strip s: px gets width*rows*bands samples of T (holes per m.holes), mask (kMaskBand)
// width*rows bytes. Returns the pixels any band of which is covered.
template <class T>
std::uint64_t renderStrip(const StripJob& job, int s, std::vector<std::uint8_t>& px_bytes,
                          std::vector<std::uint8_t>& mask) {
  // float keeps 8- and 16-bit and Float32 sums exact enough; wider types accumulate in double.
  using Acc = std::conditional_t<(sizeof(T) <= 2 || std::is_same_v<T, float>), float, double>;
  const Plan& plan = job.plan;
  const StitchOptions& o = job.o;
  const Mosaic& m = job.m;
  const int nb = m.format.count();
  const int r0 = s * job.strip, rows = std::min(job.strip, plan.height - r0), W = plan.width;
  const std::size_t npx = static_cast<std::size_t>(W) * rows;
  px_bytes.assign(npx * nb * sizeof(T), 0);
  T* out = reinterpret_cast<T*>(px_bytes.data());
  std::vector<std::uint8_t> valid(npx * nb, 0);
  // Floating point: NaN samples never blend, but a NaN is written where nothing valid lands (as
  // GDAL keeps it: a NaN that is not the nodata value is a sample to GDAL).
  std::vector<std::uint8_t> nan_seen(std::is_floating_point_v<T> ? npx * nb : 0, 0);
  const auto saw_nan = [&](std::size_t i, T v) {
    if constexpr (std::is_floating_point_v<T>)
      if (std::isnan(v)) nan_seen[i] = 1;
  };
  const bool feather = o.blend == BlendMode::kFeather, last = o.blend == BlendMode::kLast;
  std::vector<Acc> acc;
  std::vector<float> wsum;
  if (feather) {
    acc.assign(npx * nb, Acc(0));
    wsum.assign(npx * nb, 0.f);
  }
  // One source sample into output sample i (= pixel * nb + band), by the blending rule.
  const auto put = [&](std::size_t i, T v, float weight) {
    if (feather) {
      acc[i] += static_cast<Acc>(weight) * static_cast<Acc>(v);
      wsum[i] += weight;
      valid[i] = 1;
    } else if (last || !valid[i]) {
      out[i] = v;
      valid[i] = 1;
    }
  };
  const auto put_value = [&](std::size_t i, double v, float weight) {
    if (feather) {
      acc[i] += static_cast<Acc>(weight * v);
      wsum[i] += weight;
      valid[i] = 1;
    } else if (last || !valid[i]) {
      out[i] = sampleOf<T>(v);
      valid[i] = 1;
    }
  };
  const std::vector<double>& dst_nodata = m.dst_nodata;
  // Feathering warped tiles: what tiles whose kernel was complete at a sample said of it (bit 0:
  // valid, bit 1: not; copied and shifted samples count as complete and valid). A sample only
  // incomplete kernels call valid, while a complete one calls it nodata, is nodata -- as in the
  // whole image (GDAL's average, e.g., needs enough valid weight).
  std::vector<std::uint8_t> verdict(feather ? npx * nb : 0, 0);
  detail::Warped warped;
  std::vector<float> edge;
  for (std::size_t ti = 0; ti < job.tiles.size(); ++ti) {
    const Placement& pl = plan.placed[ti];
    const StitchTile& t = job.tiles[ti];
    const int y_lo = std::max(r0, pl.y0), y_hi = std::min(r0 + rows, pl.y1);
    const int x_lo = pl.x0, x_hi = pl.x1;
    if (y_lo >= y_hi || x_lo >= x_hi) continue;
    const auto d = job.cache.get(ti);
    if (!d) continue;
    const T* src = reinterpret_cast<const T*>(d->px.data());
    const auto& nodata = m.src_nodata[ti];
    const bool tile_nodata = std::any_of(nodata.begin(), nodata.end(), [](const auto& v) { return v.has_value(); }) ||
                             std::is_floating_point_v<T>;
    const auto src_ok = [&](std::size_t k, int b) {
      return (d->mask.empty() || d->mask[k]) && !isNodata<T>(src[k * nb + b], nodata[b]);
    };
    if (pl.kind == Placement::kWarp) {
      // GDAL's warper into this strip's part of the footprint, then blended like any tile;
      // feather weight = distance to the tile's edge beyond the kernel's reach (plus a trace,
      // so that a pixel no other tile covers keeps the warper's value).
      const int ww = x_hi - x_lo, wh = y_hi - y_lo;
      const GeoTransform win_gt(plan.gt().world_from_pixel() * Affine2::translation(x_lo, y_lo));
      std::vector<double> src_nd;
      if (std::any_of(nodata.begin(), nodata.end(), [](const auto& v) { return v.has_value(); }))
        for (const auto& v : nodata) src_nd.push_back(v ? *v : std::numeric_limits<double>::quiet_NaN());
      const detail::WarpSource ws{d->px.data(),
                                  m.type,
                                  nb,
                                  m.format.alpha_band,
                                  d->mask.empty() || m.format.alpha_band ? nullptr : d->mask.data(),
                                  src_nd.empty() ? nullptr : src_nd.data(),
                                  t.width,
                                  t.height,
                                  t.gt,
                                  t.crs.get(),
                                  pl.seams};
      detail::warpTile(ws, win_gt, *plan.crs, ww, wh, plan.alg, o.warp_error_px, pl.xscale, pl.yscale,
                       m.holes == Mosaic::kNodata ? dst_nodata.data() : nullptr, warped, feather ? &edge : nullptr);
      const T* wpx = reinterpret_cast<const T*>(warped.px.data());
      for (int y = 0; y < wh; ++y)
        for (int x = 0; x < ww; ++x) {
          const std::size_t k = static_cast<std::size_t>(y) * ww + x;
          const float density = warped.density.empty() ? 1.f : warped.density[k];
          const std::size_t q = static_cast<std::size_t>(y + y_lo - r0) * W + x + x_lo;
          const bool complete = feather && edge[k] > static_cast<float>(pl.margin);
          if (density <= 0) {
            if (complete)
              for (int b = 0; b < nb; ++b) verdict[q * nb + b] |= 2;
            continue;
          }
          const float wgt = feather ? density * (std::max(0.f, edge[k] - static_cast<float>(pl.margin)) + 1e-3f) : 1.f;
          for (int b = 0; b < nb; ++b) {
            const T v = wpx[k * nb + b];
            const bool ok = !(warped.density.empty() && isNodata<T>(v, dst_nodata[b]));
            if (complete) verdict[q * nb + b] |= ok ? 1 : 2;
            if (ok) put(q * nb + b, v, wgt);
          }
        }
      continue;
    }
    const bool integer = pl.kind == Placement::kCopy;
    for (int y = y_lo; y < y_hi; ++y) {
      const std::size_t orow = static_cast<std::size_t>(y - r0) * W;
      if (integer && last && d->mask.empty() && !tile_nodata) {
        // Whole-row copy: aligned tile, every sample valid, later tiles win.
        const int iv = y - static_cast<int>(pl.origin.y);
        const int u0 = x_lo - static_cast<int>(pl.origin.x);
        const std::size_t from = (static_cast<std::size_t>(iv) * t.width + u0) * nb, to = (orow + x_lo) * nb;
        const std::size_t len = static_cast<std::size_t>(x_hi - x_lo) * nb;
        std::memcpy(out + to, src + from, len * sizeof(T));
        std::memset(valid.data() + to, 1, len);
        continue;
      }
      for (int x = x_lo; x < x_hi; ++x) {
        // Tile pixel-centre index of the output pixel centre.
        const double u = x - pl.origin.x, v = y - pl.origin.y;
        const std::size_t q = orow + x;
        // Feather weight: distance (px) of the sample to the tile's nearest edge.
        const float wgt =
            feather
                ? static_cast<float>(std::max(0.0, std::min({u + 0.5, t.width - 0.5 - u, v + 0.5, t.height - 0.5 - v})))
                : 1.f;
        if (integer) {
          const int iu = static_cast<int>(u), iv = static_cast<int>(v);
          if (iu < 0 || iv < 0 || iu >= t.width || iv >= t.height) continue;
          const std::size_t k = static_cast<std::size_t>(iv) * t.width + iu;
          for (int b = 0; b < nb; ++b) {
            if (src_ok(k, b)) {
              put(q * nb + b, src[k * nb + b], wgt);
              if (feather) verdict[q * nb + b] |= 1;  // a copied sample is complete
            } else if (d->mask.empty() || d->mask[k]) {
              saw_nan(q * nb + b, src[k * nb + b]);
            }
          }
        } else {
          // The tile's own pixel area, [-0.5, w - 0.5] in pixel-centre coordinates: within half a
          // pixel of its edge the edge pixel is repeated (a shifted tile leaves no hole row).
          if (u < -0.5 || v < -0.5 || u >= t.width - 0.5 || v >= t.height - 0.5) continue;
          const double uc = std::clamp(u, 0.0, t.width - 1.0), vc = std::clamp(v, 0.0, t.height - 1.0);
          const int iu = std::min(static_cast<int>(uc), std::max(t.width - 2, 0)),
                    iv = std::min(static_cast<int>(vc), std::max(t.height - 2, 0));
          const double fu = uc - iu, fv = vc - iv;
          const std::size_t k = static_cast<std::size_t>(iv) * t.width + iu;
          for (int b = 0; b < nb; ++b) {
            if (!(src_ok(k, b) && src_ok(k + 1, b) && src_ok(k + t.width, b) && src_ok(k + t.width + 1, b))) continue;
            const double top = src[k * nb + b] * (1 - fu) + src[(k + 1) * nb + b] * fu;
            const double bot = src[(k + t.width) * nb + b] * (1 - fu) + src[(k + t.width + 1) * nb + b] * fu;
            put_value(q * nb + b, top * (1 - fv) + bot * fv, wgt);
            if (feather) verdict[q * nb + b] |= 1;  // so is a shifted one
          }
        }
      }
    }
  }
  if (feather)
    for (std::size_t i = 0; i < acc.size(); ++i) {
      if (verdict[i] == 2)
        valid[i] = 0;
      else if (wsum[i] > 0)
        out[i] = sampleOf<T>(static_cast<double>(acc[i] / wsum[i]));
    }
  // Holes, coverage, mask.
  std::uint64_t covered = 0;
  if (m.holes == Mosaic::kMaskBand) mask.assign(npx, 0);
  for (std::size_t q = 0; q < npx; ++q) {
    bool any = false;
    for (int b = 0; b < nb; ++b) {
      const std::size_t i = q * nb + b;
      if (valid[i])
        any = true;
      else if (!nan_seen.empty() && nan_seen[i])
        out[i] = std::numeric_limits<T>::quiet_NaN();
      else
        out[i] = m.holes == Mosaic::kNodata ? sampleOf<T>(m.dst_nodata[b]) : T(0);
    }
    covered += any;
    if (m.holes == Mosaic::kMaskBand) mask[q] = any ? 255 : 0;
  }
  return covered;
}

using RenderFn = std::uint64_t (*)(const StripJob&, int, std::vector<std::uint8_t>&, std::vector<std::uint8_t>&);

RenderFn rendererFor(GDALDataType type) {
  switch (type) {
    case GDT_Byte:
      return &renderStrip<std::uint8_t>;
    case GDT_UInt16:
      return &renderStrip<std::uint16_t>;
    case GDT_Int16:
      return &renderStrip<std::int16_t>;
    case GDT_UInt32:
      return &renderStrip<std::uint32_t>;
    case GDT_Int32:
      return &renderStrip<std::int32_t>;
    case GDT_UInt64:
      return &renderStrip<std::uint64_t>;
    case GDT_Int64:
      return &renderStrip<std::int64_t>;
    case GDT_Float32:
      return &renderStrip<float>;
    case GDT_Float64:
      return &renderStrip<double>;
    default:
      throw Error("stitch", std::string("data type ") + GDALGetDataTypeName(type) + " is not supported");
  }
}

// --gcp: reads the control points, fits world_from_mosaic_pixel, warns outliers; the report part.
json georeferenceFromGcps(const fs::path& path, const std::vector<StitchTile>& tiles,
                          const std::vector<Placement>& placed, GeoTransform* out_gt) {
  const CsvTable t = CsvTable::read(path, "stitch", /*comments=*/true);
  t.require({"col", "row", "x", "y"});
  std::map<std::string, std::size_t> tile_of;
  for (std::size_t i = 0; i < tiles.size(); ++i) tile_of[tiles[i].name] = i;
  std::vector<ControlPoint> pts;
  std::vector<std::string> names;
  for (std::size_t l = 0; l < t.rows(); ++l) {
    Vec2 px{t.number(l, "col"), t.number(l, "row")};
    if (t.has("tile") && !t.text(l, "tile").empty()) {
      const std::string& tile = t.text(l, "tile");
      const auto it = tile_of.find(tile);
      if (it == tile_of.end()) throw Error("stitch", t.where(l) + ": tile " + tile + " is not among the input tiles");
      px = px + placed[it->second].origin;
    }
    pts.push_back({px, {t.number(l, "x"), t.number(l, "y")}});
    names.push_back(t.has("name") ? t.text(l, "name") : "line " + std::to_string(t.line(l)));
  }
  AffineFit fit;
  try {
    fit = fitAffine(pts);
  } catch (const Error& e) {
    throw Error("stitch", path.string() + ": " + e.what());
  }
  *out_gt = GeoTransform(fit.to_from_from);
  json points = json::array(), outliers = json::array();
  for (std::size_t i = 0; i < pts.size(); ++i)
    points.push_back({{"name", names[i]},
                      {"mosaic_px", {pts[i].from.x, pts[i].from.y}},
                      {"world", {pts[i].to.x, pts[i].to.y}},
                      {"residual", fit.residuals[i]}});
  for (std::size_t i : fit.outliers) {
    log::warn("stitch: control point {} ({}): residual {} is an outlier (rms {})", names[i], path.string(),
              formatDouble(fit.residuals[i]), formatDouble(fit.rms));
    outliers.push_back(names[i]);
  }
  const AffineDecomposition dec = decompose(fit.to_from_from);
  return {{"file", path.string()},
          {"points", points},
          {"rms", fit.rms},
          {"max_residual", fit.max_residual},
          {"outliers", outliers},
          {"rotation_deg", dec.rotation_deg},
          {"scale", {dec.scale_x, dec.scale_y}}};
}

// The mosaic streamed into `writer`: strips in parallel batches, written in order, each batch's
// tiles decoded side by side first.
struct Rendered {
  std::uint64_t covered = 0;     // pixels any band of which is covered
  std::size_t decodes = 0;       // tile decodes (each tile once unless evicted and needed again)
  std::vector<std::string> bad;  // tiles skipped while rendering (--skip-bad), with the reason
};

Rendered renderMosaic(const Plan& plan, const std::vector<StitchTile>& tiles, const StitchOptions& o,
                      const Mosaic& mosaic, GeoTiffWriter& writer, bool write_mask) {
  const std::vector<Placement>& placed = plan.placed;
  TileCache cache(tiles, o, mosaic.type);
  // Strip height: 512 rows (one block row), halved until the strips in flight (samples, validity
  // and feather accumulators) stay near 128 MB.
  const double px_bytes =
      static_cast<double>(mosaic.format.pixelBytes()) + mosaic.format.count() + 1 +
      (o.blend == BlendMode::kFeather ? mosaic.format.count() * (mosaic.format.sampleBytes() <= 4 ? 8.0 : 12.0) : 0.0);
  int strip = 512;
  while (strip > 16 && static_cast<double>(plan.width) * strip * px_bytes * std::max(1, o.threads) > 128e6) strip /= 2;
  const int strips = (plan.height + strip - 1) / strip;
  Progress progress("stitch", static_cast<std::uint64_t>(strips));
  Rendered out;
  const StripJob job{plan, tiles, o, mosaic, cache, strip};
  const RenderFn render = rendererFor(mosaic.type);
  const int batch = std::max(1, o.threads);
  std::vector<std::vector<std::uint8_t>> bufs(batch), masks(batch);
  std::vector<std::uint64_t> cov(batch);
  std::vector<double> placed_bottom(tiles.size());
  for (std::size_t i = 0; i < tiles.size(); ++i) placed_bottom[i] = placed[i].y1;
  for (int s0 = 0; s0 < strips; s0 += batch) {
    const int n = std::min(batch, strips - s0);
    // The tiles this batch of strips needs, decoded side by side first (a PNG's inflate is one
    // thread's work: strip by strip, one tile after another, decoding was serial), as far as the
    // cache holds them; the strips then find them decoded.
    {
      const int r_lo = s0 * strip, r_hi = std::min(plan.height, (s0 + n) * strip);
      std::vector<std::size_t> need;
      double bytes = 0;
      for (std::size_t i = 0; i < tiles.size(); ++i)
        if (placed[i].y0 < r_hi && placed[i].y1 > r_lo && placed[i].x0 < placed[i].x1) {
          bytes += static_cast<double>(tiles[i].width) * tiles[i].height * mosaic.format.pixelBytes();
          if (bytes > 0.75 * static_cast<double>(o.max_memory)) break;
          need.push_back(i);
        }
      parallelFor(need.size(), batch, [&](std::size_t k) { cache.get(need[k]); });
    }
    parallelFor(static_cast<std::size_t>(n), n,
                [&](std::size_t k) { cov[k] = render(job, s0 + static_cast<int>(k), bufs[k], masks[k]); });
    for (int k = 0; k < n; ++k) {
      const int r0 = (s0 + k) * strip, rows = std::min(strip, plan.height - r0);
      writer.writeRows(r0, rows, bufs[k].data());
      if (write_mask) writer.writeMaskRows(r0, rows, masks[k].data());
      out.covered += cov[k];
      cache.evictAbove(static_cast<double>(r0 + rows), placed_bottom);
      progress.add();
    }
  }
  progress.finish();
  out.decodes = cache.decodes();
  for (const auto& [i, msg] : cache.bad()) out.bad.push_back(msg);
  return out;
}

// The finished GeoTIFF at `tiff` re-encoded by GDAL's COG driver into o.output (atomically).
void writeCog(const fs::path& tiff, const StitchOptions& o) {
  GDALDriver* cog = GetGDALDriverManager()->GetDriverByName("COG");
  if (!cog) throw Error("stitch", "--cog: this GDAL has no COG driver");
  AtomicOutput out(o.output, o.overwrite, "stitch");
  clearGdalError();
  GDALDatasetUniquePtr src(GDALDataset::Open(tiff.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY));
  if (!src) throwGdalError("stitch", "cannot reopen " + tiff.string() + " for the COG");
  CPLStringList co;
  co.SetNameValue("COMPRESS", o.tiff.compress.c_str());
  co.SetNameValue("BLOCKSIZE", std::to_string(o.tiff.block_size).c_str());
  co.SetNameValue("NUM_THREADS", std::to_string(o.threads).c_str());
  if (o.tiff.compress == "DEFLATE" || o.tiff.compress == "ZSTD" || o.tiff.compress == "LZW")
    co.SetNameValue("PREDICTOR", "YES");
  co.SetNameValue("BIGTIFF", "IF_SAFER");
  clearGdalError();
  GDALDatasetUniquePtr dst(cog->CreateCopy(out.tempPath().c_str(), src.get(), FALSE, co.List(), nullptr, nullptr));
  if (!dst) throwGdalError("stitch", "output " + o.output.string() + ": COG creation failed");
  dst.reset();  // flushed and closed before the rename
  out.commit();
}

// Ground metres per pixel along x and y at the grid's centre (geodesic, WGS84); nullopt for a CRS
// without a transformation to WGS84 (an engineering or local CRS), which the report says as null.
std::optional<std::array<double, 2>> metresPerPixelAtCentre(const Crs& crs, const GeoTransform& gt, int width,
                                                            int height) {
  try {
    const CrsTransform to_ll(crs, Crs::fromEpsg(4326));
    const Vec2 c{width / 2.0, height / 2.0};
    const Vec2 a = to_ll.apply(gt.worldFromPixel(c)), bx = to_ll.apply(gt.worldFromPixel(c + Vec2{1, 0})),
               by = to_ll.apply(gt.worldFromPixel(c + Vec2{0, 1}));
    return std::array<double, 2>{geodesicInverse({a.y, a.x}, {bx.y, bx.x}).distance_m,
                                 geodesicInverse({a.y, a.x}, {by.y, by.x}).distance_m};
  } catch (const Error& e) {
    log::debug("stitch: no metres per pixel for the report ({}): {}", crs.name(), e.message());
    return std::nullopt;
  }
}

// The settings that shape the mosaic, as the report's "options" (not threads or memory limits).
json stitchOptionsJson(const StitchOptions& o, bool any_warp) {
  const auto opt = [](const auto& v) { return v ? json(*v) : json(nullptr); };
  return {{"input", o.input.string()},
          {"recursive", o.recursive},
          {"pattern", o.pattern},
          {"src_crs", o.src_crs},
          {"resolution", o.resolution},
          {"zoom", o.zoom},
          {"scale", o.scale},
          {"crop", {{"top", o.crop_top}, {"bottom", o.crop_bottom}, {"left", o.crop_left}, {"right", o.crop_right}}},
          {"bbox", opt(o.bbox)},
          {"dst_crs", o.dst_crs},
          {"tr", opt(o.tr)},
          // The method used: bilinear when tiles were warped without --resample.
          {"resample", any_warp ? json(o.resample.empty() ? "bilinear" : o.resample) : json(o.resample)},
          {"warp_error_px", o.warp_error_px},
          {"register", o.register_tiles},
          {"prior_px", o.prior_px},
          {"blend", enumName(kBlendModeNames, o.blend)},
          {"tiff",
           {{"block_size", o.tiff.block_size},
            {"compress", o.tiff.compress},
            {"predictor", o.tiff.predictor},
            {"creation_options", o.tiff.creation_options}}},
          {"overviews", o.overviews},
          {"cog", o.cog},
          {"skip_bad", o.skip_bad},
          {"gcp_crs", o.gcp_crs},
          {"src_nodata", o.src_nodata},
          {"dst_nodata", opt(o.dst_nodata)},
          {"output_type", o.output_type}};
}

}  // namespace

json stitch(const StitchOptions& o) {
  o.check();
  initGdal();
  if (o.cog && !GetGDALDriverManager()->GetDriverByName("COG"))  // before any work
    throw Error("stitch", "--cog: this GDAL has no COG driver");
  RunReport report("cvml-stitch");                   // starts the clock of its timings
  checkOutputPath(o.output, o.overwrite, "stitch");  // fail before any work
  checkOutputPath(o.output.string() + ".json", o.overwrite, "stitch");
  std::vector<std::string> skipped;
  std::vector<StitchTile> tiles = discoverTiles(o, &skipped);
  const Mosaic mosaic = mosaicOf(tiles, o);
  Plan plan = planGrid(tiles, o);
  if (mosaic.palette()) plan.alg = GRA_NearestNeighbour;  // indices: near only (mosaicOf checked --resample)
  report.phase("discovery_and_grid");
  const Crs& crs = *plan.crs;
  log::info("stitch: {} tiles -> {} x {} px, {}", tiles.size(), plan.width, plan.height, crs.name());

  json reg = json::object();
  std::vector<Vec2> corr(tiles.size(), {0, 0});
  if (o.register_tiles) {
    for (std::size_t i = 0; i < tiles.size(); ++i)
      if (!plan.direct[i])
        throw Error("stitch", "--register: tile " + tiles[i].name +
                                  " would be reprojected or resampled; register tiles in "
                                  "the output CRS at their own pixel size, then reproject the mosaic");
    corr = registerTiles(tiles, o.prior_px, o.threads, &reg);
    report.phase("registration");
    for (std::size_t i = 0; i < tiles.size(); ++i) tiles[i].correction = corr[i];
  }
  placeTiles(plan, tiles, corr, o, mosaic.palette());
  const std::vector<Placement>& placed = plan.placed;
  const bool any_warp =
      std::any_of(placed.begin(), placed.end(), [](const Placement& p) { return p.kind == Placement::kWarp; });

  GeoTiffOptions topt = o.tiff;
  topt.threads = std::max(topt.threads, o.threads);
  topt.mask = mosaic.holes == Mosaic::kMaskBand;  // holes: an internal 1-bit mask (cheaper than a band)
  topt.own_deflate = !o.cog;                      // our parallel DEFLATE (8-bit; the COG driver re-encodes anyway)
  // Decoded tiles live in our own cache; GDAL's block cache only needs the blocks in flight.
  GDALSetCacheMax64(std::min<GIntBig>(GDALGetCacheMax64(), GIntBig{64} << 20));
  // The georeference written: the grid's, or the --gcp fit's.
  GeoTransform out_gt = plan.gt();
  Crs out_crs = crs;
  json gcp_report = nullptr;
  if (!o.gcp.empty()) {
    for (std::size_t i = 0; i < tiles.size(); ++i)
      if (placed[i].kind == Placement::kWarp)
        throw Error("stitch", "--gcp: tile " + tiles[i].name +
                                  " would be reprojected; control points georeference a "
                                  "mosaic of tiles on one grid");
    if (!o.gcp_crs.empty()) out_crs = Crs::fromUserInput(o.gcp_crs);
    gcp_report = georeferenceFromGcps(o.gcp, tiles, placed, &out_gt);
    gcp_report["crs"] = out_crs.name();
  }
  // A COG is made by GDAL's COG driver from a finished GeoTIFF: write that beside the output first.
  const fs::path tiff_path = o.cog ? fs::path(o.output.string() + ".cvml-gtiff.tif") : o.output;
  GeoTiffWriter writer(tiff_path, plan.width, plan.height, mosaic.format, out_gt, out_crs, topt, o.overwrite || o.cog,
                       "stitch");
  const Rendered rendered = renderMosaic(plan, tiles, o, mosaic, writer, topt.mask);
  if (o.overviews && !o.cog) writer.buildOverviews();
  writer.close();
  report.phase("mosaic_written");
  if (o.cog) {
    struct Remove {  // the intermediate GeoTIFF goes whatever happens
      fs::path p;
      ~Remove() {
        std::error_code ec;
        fs::remove(p, ec);
      }
    } cleanup{tiff_path};
    writeCog(tiff_path, o);
    report.phase("cog_written");
  }
  const auto mpp = metresPerPixelAtCentre(out_crs, out_gt, plan.width, plan.height);
  skipped.insert(skipped.end(), rendered.bad.begin(), rendered.bad.end());
  // Inputs: every tile (its own file; world files and .prj sidecars GDAL reads are not listed) and
  // the CSVs that placed or georeferenced them.
  std::vector<RunReport::File> inputs;
  for (std::size_t i = 0; i < tiles.size(); ++i)
    inputs.push_back({tiles[i].name,
                      tiles[i].path,
                      {{"width", tiles[i].width},
                       {"height", tiles[i].height},
                       {"georeference", tiles[i].source},
                       {"crs", tiles[i].crs->name()},
                       {"placement", Placement::name(placed[i].kind)}}});
  if (!o.index.empty()) inputs.push_back({o.index.string(), o.index, {{"role", "index"}}});
  if (!o.gcp.empty()) inputs.push_back({o.gcp.string(), o.gcp, {{"role", "gcp"}}});
  report.addInputs(inputs, o.threads);
  report.addOutput(o.output.filename().string(), o.output, {{"role", "mosaic"}});
  report.phase("hashed");
  report.options() = stitchOptionsJson(o, any_warp);
  report["skipped"] = skipped;
  report["grid"] = {{"crs", out_crs.name()},
                    {"epsg", out_crs.epsg() ? json(*out_crs.epsg()) : json(nullptr)},
                    {"width", plan.width},
                    {"height", plan.height},
                    {"geotransform", out_gt.toGdal()},
                    {"metres_per_pixel_at_centre", mpp ? json(*mpp) : json(nullptr)}};
  report["registration"] = reg;
  report["gcp"] = gcp_report;
  report["coverage"] = static_cast<double>(rendered.covered) / (static_cast<double>(plan.width) * plan.height);
  report["tile_decodes"] = rendered.decodes;
  // Tile names and control-point names come from file systems and CSVs and need not be UTF-8; JSON
  // must be: invalid bytes become U+FFFD in this (informational) report instead of an exception.
  report.write(o.output.string() + ".json", o.overwrite, "stitch", ReportUtf8::kReplace);
  return report.toJson();
}

}  // namespace cvml::geo
