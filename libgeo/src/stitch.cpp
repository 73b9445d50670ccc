// cvml-stitch: the output grid, tile placement, the streamed mosaic, --gcp, the report.
#include "cvml/geo/stitch.hpp"

#include <GeographicLib/Geodesic.hpp>
#include <gdal_priv.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <cmath>
#include <limits>
#include <list>
#include <map>
#include <mutex>
#include <optional>
#include <unordered_map>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/text.hpp"
#include "cvml/geo/control_points.hpp"
#include "cvml/geo/crs.hpp"
#include "cvml/geo/gdal_support.hpp"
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

std::shared_ptr<TileData> decodeTile(const StitchTile& t) {
  Opened f;
  clearGdalError();
  f.ds = static_cast<GDALDataset*>(GDALOpenEx(t.path.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY, nullptr, nullptr, nullptr));
  if (!f.ds) throwGdalError("stitch", "tile " + t.name + ": cannot read");
  auto d = std::make_shared<TileData>();
  d->w = t.width;
  d->h = t.height;
  const int nb = f.ds->GetRasterCount();
  int bands[3] = {1, nb >= 3 ? 2 : 1, nb >= 3 ? 3 : 1};
  d->rgb.resize(static_cast<std::size_t>(d->w) * d->h * 3);
  clearGdalError();
  if (f.ds->RasterIO(GF_Read, t.crop_x, t.crop_y, d->w, d->h, d->rgb.data(), d->w, d->h, GDT_Byte, 3, bands, 3,
                     static_cast<GSpacing>(3) * d->w, 1, nullptr) != CE_None)
    throwGdalError("stitch", "tile " + t.name + ": cannot decode");
  int alpha = 0;
  for (int b = 1; b <= nb; ++b)
    if (f.ds->GetRasterBand(b)->GetColorInterpretation() == GCI_AlphaBand) alpha = b;
  if (alpha) {
    d->mask.resize(static_cast<std::size_t>(d->w) * d->h);
    if (f.ds->GetRasterBand(alpha)->RasterIO(GF_Read, t.crop_x, t.crop_y, d->w, d->h, d->mask.data(), d->w, d->h,
                                             GDT_Byte, 1, d->w, nullptr) != CE_None)
      throwGdalError("stitch", "tile " + t.name + ": cannot decode alpha");
  }
  return d;
}

}  // namespace detail

namespace {

using detail::decodeTile;

class TileCache {
 public:
  TileCache(const std::vector<StitchTile>& tiles, const StitchOptions& o) : tiles_(tiles), o_(o) {}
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
    std::shared_ptr<TileData> d;
    try {
      d = decodeTile(tiles_[i]);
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
    bytes_ += d->rgb.size() + d->mask.size();
    while (bytes_ > o_.max_memory && lru_.size() > 1) {
      const std::size_t old = lru_.back();
      lru_.pop_back();
      auto v = map_.find(old);
      bytes_ -= v->second.first->rgb.size() + v->second.first->mask.size();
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
        bytes_ -= v->second.first->rgb.size() + v->second.first->mask.size();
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
  std::mutex m_;
  std::list<std::size_t> lru_;
  std::unordered_map<std::size_t, std::pair<std::shared_ptr<TileData>, std::list<std::size_t>::iterator>> map_;
  std::map<std::size_t, std::string> bad_;
  std::size_t bytes_ = 0;
  std::size_t decodes_ = 0;
};

// Where each tile goes on the output grid and how its pixels get there.
struct Placement {
  enum Kind { kCopy, kShift, kWarp } kind = kCopy;
  Vec2 origin;                         // kCopy/kShift: output px of the tile's (0,0) corner
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;  // footprint in output px, clipped to the grid (may be empty)
  double margin = 0;                   // kWarp: source px near the tile's edge that the kernel
                                       // would need pixels beyond it for
  static const char* name(Kind k) { return k == kCopy ? "copy" : k == kShift ? "shift" : "warp"; }
};

struct Plan {
  std::shared_ptr<const Crs> crs;
  double x0 = 0, y0 = 0, res_x = 0, res_y = 0;  // top-left corner; pixel sizes (> 0)
  int width = 0, height = 0;
  std::vector<char> direct;                     // tile already in crs at (res_x, res_y)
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
double gridTolerancePx(double px) { return 1e-6 + 1e-9 * std::abs(px); }

std::string gigapixels(double px) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3g", px / 1e9);
  return b;
}

Plan planGrid(const std::vector<StitchTile>& tiles, const StitchOptions& o) {
  Plan plan;
  if (!o.dst_crs.empty()) {
    plan.crs = std::make_shared<const Crs>(Crs::fromUserInput(o.dst_crs));
  } else {
    plan.crs = tiles[0].crs;
    for (const auto& t : tiles)
      if (t.crs != tiles[0].crs)
        throw Error("stitch", "tile " + t.name + ": CRS " + t.crs->name() + " differs from " + tiles[0].crs->name() + " of " +
                                  tiles[0].name + ": give --dst-crs to reproject all tiles onto one grid");
  }
  if (!o.resample.empty()) plan.alg = detail::resampleAlgorithm(o.resample);
  const std::size_t n = tiles.size();
  std::vector<char> same(n);
  std::map<const Crs*, bool> same_of;
  for (std::size_t i = 0; i < n; ++i) {
    auto it = same_of.find(tiles[i].crs.get());
    if (it == same_of.end()) it = same_of.emplace(tiles[i].crs.get(), tiles[i].crs->isSame(*plan.crs)).first;
    same[i] = it->second;
  }
  plan.suggestion.resize(n);
  for (std::size_t i = 0; i < n; ++i)
    if (!same[i]) plan.suggestion[i] = detail::suggestWarp(tiles[i].width, tiles[i].height, tiles[i].gt, *tiles[i].crs, *plan.crs);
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
    // gdalwarp's suggestions for the reprojected ones.
    const bool any_same = std::any_of(same.begin(), same.end(), [](char c) { return c != 0; });
    plan.res_x = plan.res_y = 1e300;
    for (std::size_t i = 0; i < n; ++i) {
      if (any_same && !same[i]) continue;
      const auto r = same[i] ? own(i) : std::array<double, 2>{plan.suggestion[i]->resolution, plan.suggestion[i]->resolution};
      if (same[i] && same[0] && o.resample.empty()) {
        const auto r0 = own(0);
        if (!sameSize(r[0], r0[0]) || !sameSize(r[1], r0[1]))
          throw Error("stitch", "tile " + tiles[i].name + ": pixel size " + formatDouble(r[0]) + " x " + formatDouble(r[1]) +
                                    " differs from " + formatDouble(r0[0]) + " x " + formatDouble(r0[1]) + " of " + tiles[0].name +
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
    } else {
      minx = std::min(minx, plan.suggestion[i]->min_x);
      maxx = std::max(maxx, plan.suggestion[i]->max_x);
      miny = std::min(miny, plan.suggestion[i]->min_y);
      maxy = std::max(maxy, plan.suggestion[i]->max_y);
    }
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
  const double w = std::ceil(wx - gridTolerancePx(wx)), h = std::ceil(hy - gridTolerancePx(hy));
  if (!(w >= 1 && h >= 1) || w > 4e9 || h > 4e9 || w > std::numeric_limits<int>::max() || h > std::numeric_limits<int>::max())
    throw Error("stitch", "output grid of " + formatDouble(w) + " x " + formatDouble(h) + " px is not possible (check --tr and --bbox)");
  if (w * h > o.max_pixels)
    throw Error("stitch", "output grid of " + formatDouble(w) + " x " + formatDouble(h) + " px (" + gigapixels(w * h) + " gigapixels) is more than --max-pixels " + formatDouble(o.max_pixels) +
                              ": check the tiles' georeference, --dst-crs and --tr, or raise --max-pixels");
  plan.width = static_cast<int>(w);
  plan.height = static_cast<int>(h);
  return plan;
}

// Fills plan.placed; corrections (output px) move direct tiles.
void placeTiles(Plan& plan, const std::vector<StitchTile>& tiles, const std::vector<Vec2>& corr, const StitchOptions& o) {
  plan.placed.assign(tiles.size(), {});
  const bool shift_ok = o.resample.empty() || o.resample == "bilinear";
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
      if (integer || shift_ok) {
        p.kind = integer ? Placement::kCopy : Placement::kShift;
        p.origin = integer ? Vec2{std::round(q.x), std::round(q.y)} : q;
        clip(p, p.origin.x, p.origin.y, p.origin.x + t.width, p.origin.y + t.height);
        continue;
      }
    }
    p.kind = Placement::kWarp;
    if (!plan.suggestion[i]) plan.suggestion[i] = detail::suggestWarp(t.width, t.height, t.gt, *t.crs, *plan.crs);
    const detail::WarpSuggestion& s = *plan.suggestion[i];
    clip(p, (s.min_x - plan.x0) / plan.res_x - 2, (plan.y0 - s.max_y) / plan.res_y - 2, (s.max_x - plan.x0) / plan.res_x + 2,
         (plan.y0 - s.min_y) / plan.res_y + 2);
    // The kernel widens with down-sampling (output px larger than the tile's), as in GDAL's warper.
    const double scale = std::max({1.0, plan.res_x / s.resolution, plan.res_y / s.resolution});
    p.margin = detail::kernelRadius(plan.alg) * scale + 1.0;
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
    points.push_back({{"name", names[i]}, {"mosaic_px", {pts[i].from.x, pts[i].from.y}}, {"world", {pts[i].to.x, pts[i].to.y}},
                      {"residual", fit.residuals[i]}});
  for (std::size_t i : fit.outliers) {
    log::warn("stitch: control point {} ({}): residual {} is an outlier (rms {})", names[i], path.string(),
              formatDouble(fit.residuals[i]), formatDouble(fit.rms));
    outliers.push_back(names[i]);
  }
  const AffineDecomposition dec = decompose(fit.to_from_from);
  return {{"file", path.string()}, {"points", points}, {"rms", fit.rms}, {"max_residual", fit.max_residual},
          {"outliers", outliers}, {"rotation_deg", dec.rotation_deg}, {"scale", {dec.scale_x, dec.scale_y}}};
}

}  // namespace

json stitch(const StitchOptions& o) {
  o.check();
  initGdal();
  const auto t_start = std::chrono::steady_clock::now();
  const auto since = [&t_start] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count(); };
  json timings = json::object();  // seconds since the start at the end of each phase
  checkOutputPath(o.output, o.overwrite, "stitch");  // fail before any work
  checkOutputPath(o.output.string() + ".json", o.overwrite, "stitch");
  std::vector<std::string> skipped;
  std::vector<StitchTile> tiles = discoverTiles(o, &skipped);
  Plan plan = planGrid(tiles, o);
  timings["discovery_and_grid"] = since();
  const Crs& crs = *plan.crs;
  log::info("stitch: {} tiles -> {} x {} px, {}", tiles.size(), plan.width, plan.height, crs.name());

  json reg = json::object();
  std::vector<Vec2> corr(tiles.size(), {0, 0});
  if (o.register_tiles) {
    for (std::size_t i = 0; i < tiles.size(); ++i)
      if (!plan.direct[i])
        throw Error("stitch", "--register: tile " + tiles[i].name + " would be reprojected or resampled; register tiles in "
                                  "the output CRS at their own pixel size, then reproject the mosaic");
    corr = registerTiles(tiles, o.prior_px, o.threads, &reg);
    timings["registration"] = since();
    for (std::size_t i = 0; i < tiles.size(); ++i) tiles[i].correction = corr[i];
  }
  placeTiles(plan, tiles, corr, o);
  const std::vector<Placement>& placed = plan.placed;
  const bool any_warp = std::any_of(placed.begin(), placed.end(), [](const Placement& p) { return p.kind == Placement::kWarp; });

  GeoTiffOptions topt = o.tiff;
  topt.threads = std::max(topt.threads, o.threads);
  topt.mask = true;  // holes: an internal 1-bit mask (cheaper than a 4th band)
  topt.own_deflate = !o.cog;  // our parallel DEFLATE (the COG driver re-encodes anyway)
  // Decoded tiles live in our own cache; GDAL's block cache only needs the blocks in flight.
  GDALSetCacheMax64(std::min<GIntBig>(GDALGetCacheMax64(), GIntBig{64} << 20));
  // The georeference written: the grid's, or the --gcp fit's.
  GeoTransform out_gt = plan.gt();
  Crs out_crs = crs;
  json gcp_report = nullptr;
  if (!o.gcp.empty()) {
    for (std::size_t i = 0; i < tiles.size(); ++i)
      if (placed[i].kind == Placement::kWarp)
        throw Error("stitch", "--gcp: tile " + tiles[i].name + " would be reprojected; control points georeference a "
                                  "mosaic of tiles on one grid");
    if (!o.gcp_crs.empty()) out_crs = Crs::fromUserInput(o.gcp_crs);
    gcp_report = georeferenceFromGcps(o.gcp, tiles, placed, &out_gt);
    gcp_report["crs"] = out_crs.name();
  }
  // A COG is made by GDAL's COG driver from a finished GeoTIFF: write that beside the output first.
  const fs::path tiff_path = o.cog ? fs::path(o.output.string() + ".cvml-gtiff.tif") : o.output;
  GeoTiffWriter writer(tiff_path, plan.width, plan.height, 3, out_gt, out_crs, topt, o.overwrite || o.cog, "stitch");
  TileCache cache(tiles, o);
  // Strip height: 512 rows (one block row), or 256 for very wide mosaics so that the strips in
  // flight (RGBA + feather accumulators, ~20 bytes/px each) stay near 128 MB.
  const int strip = static_cast<double>(plan.width) * 512 * 20 * std::max(1, o.threads) > 128e6 ? 256 : 512;
  const int strips = (plan.height + strip - 1) / strip;
  Progress progress("stitch", static_cast<std::uint64_t>(strips));
  std::uint64_t covered = 0;
  std::mutex covered_m;
  const auto render = [&](int s, std::vector<std::uint8_t>& out) {
    const int r0 = s * strip, rows = std::min(strip, plan.height - r0), W = plan.width;
    out.assign(static_cast<std::size_t>(W) * rows * 4, 0);
    std::vector<float> acc, wsum;
    const bool feather = o.blend == "feather";
    if (feather) {
      acc.assign(static_cast<std::size_t>(W) * rows * 3, 0.f);
      wsum.assign(static_cast<std::size_t>(W) * rows, 0.f);
    }
    std::vector<std::uint8_t> warped;
    std::vector<float> edge;
    const auto visit = [&](std::size_t i) {
      const Placement& pl = placed[i];
      const StitchTile& t = tiles[i];
      const int y_lo = std::max(r0, pl.y0), y_hi = std::min(r0 + rows, pl.y1);
      const int x_lo = pl.x0, x_hi = pl.x1;
      if (y_lo >= y_hi || x_lo >= x_hi) return;
      const auto d = cache.get(i);
      if (!d) return;
      if (pl.kind == Placement::kWarp) {
        // GDAL's warper into this strip's part of the footprint, then blended like any tile;
        // feather weight = distance to the tile's edge beyond the kernel's reach (plus a trace,
        // so that a pixel no other tile covers keeps the warper's value).
        const int ww = x_hi - x_lo, wh = y_hi - y_lo;
        const GeoTransform win_gt(plan.gt().world_from_pixel() * Affine2::translation(x_lo, y_lo));
        const detail::WarpSource src{d->rgb.data(), d->mask.empty() ? nullptr : d->mask.data(), t.width, t.height, t.gt,
                                     t.crs.get()};
        detail::warpTile(src, win_gt, crs, ww, wh, plan.alg, o.warp_error_px, warped, feather ? &edge : nullptr);
        for (int y = 0; y < wh; ++y)
          for (int x = 0; x < ww; ++x) {
            const std::size_t k = static_cast<std::size_t>(y) * ww + x;
            const std::uint8_t* px = &warped[4 * k];
            if (px[3] == 0) continue;
            const std::size_t q = static_cast<std::size_t>(y + y_lo - r0) * W + x + x_lo;
            std::uint8_t* op = &out[4 * q];
            if (feather) {
              const float wgt = px[3] / 255.f * (std::max(0.f, edge[k] - static_cast<float>(pl.margin)) + 1e-3f);
              for (int ch = 0; ch < 3; ++ch) acc[3 * q + ch] += wgt * px[ch];
              wsum[q] += wgt;
              op[3] = 255;
            } else if (o.blend == "last" || op[3] == 0) {
              std::copy_n(px, 3, op);
              op[3] = 255;
            }
          }
        return;
      }
      const bool integer = pl.kind == Placement::kCopy;
      for (int y = y_lo; y < y_hi; ++y) {
        std::uint8_t* orow = out.data() + static_cast<std::size_t>(y - r0) * W * 4;
        if (integer && !feather && d->mask.empty()) {
          // Whole-row copy: aligned tile, no mask.
          const int iv = y - static_cast<int>(pl.origin.y);
          const int u0 = x_lo - static_cast<int>(pl.origin.x);
          const std::uint8_t* src = &d->rgb[(static_cast<std::size_t>(iv) * t.width + u0) * 3];
          std::uint8_t* op = orow + 4 * x_lo;
          const bool last = o.blend == "last";
          for (int x = x_lo; x < x_hi; ++x, src += 3, op += 4)
            if (last || op[3] == 0) {
              op[0] = src[0];
              op[1] = src[1];
              op[2] = src[2];
              op[3] = 255;
            }
          continue;
        }
        for (int x = x_lo; x < x_hi; ++x) {
          // Tile pixel-centre index of the output pixel centre.
          const double u = x - pl.origin.x, v = y - pl.origin.y;
          std::uint8_t px[3];
          if (integer) {
            const int iu = static_cast<int>(u), iv = static_cast<int>(v);
            if (iu < 0 || iv < 0 || iu >= t.width || iv >= t.height) continue;
            const std::size_t k = static_cast<std::size_t>(iv) * t.width + iu;
            if (!d->mask.empty() && !d->mask[k]) continue;
            std::copy_n(&d->rgb[3 * k], 3, px);
          } else {
            if (u < 0 || v < 0 || u > t.width - 1 || v > t.height - 1) continue;
            const int iu = std::min(static_cast<int>(u), t.width - 2), iv = std::min(static_cast<int>(v), t.height - 2);
            const double fu = u - iu, fv = v - iv;
            const std::size_t k = static_cast<std::size_t>(iv) * t.width + iu;
            if (!d->mask.empty() && !(d->mask[k] && d->mask[k + 1] && d->mask[k + t.width] && d->mask[k + t.width + 1])) continue;
            for (int ch = 0; ch < 3; ++ch) {
              const double top = d->rgb[3 * k + ch] * (1 - fu) + d->rgb[3 * (k + 1) + ch] * fu;
              const double bot = d->rgb[3 * (k + t.width) + ch] * (1 - fu) + d->rgb[3 * (k + t.width + 1) + ch] * fu;
              px[ch] = static_cast<std::uint8_t>(std::lround(top * (1 - fv) + bot * fv));
            }
          }
          std::uint8_t* op = orow + 4 * x;
          if (feather) {
            // Distance (px) of the sample to the tile's nearest edge.
            const double wgt = std::max(0.0, std::min({u + 0.5, t.width - 0.5 - u, v + 0.5, t.height - 0.5 - v}));
            const std::size_t q = static_cast<std::size_t>(y - r0) * W + x;
            for (int ch = 0; ch < 3; ++ch) acc[3 * q + ch] += static_cast<float>(wgt) * px[ch];
            wsum[q] += static_cast<float>(wgt);
            op[3] = 255;
          } else if (o.blend == "last" || op[3] == 0) {
            op[0] = px[0];
            op[1] = px[1];
            op[2] = px[2];
            op[3] = 255;
          }
        }
      }
    };
    for (std::size_t i = 0; i < tiles.size(); ++i) visit(i);
    if (feather)
      for (std::size_t q = 0; q < wsum.size(); ++q)
        if (wsum[q] > 0)
          for (int ch = 0; ch < 3; ++ch)
            out[4 * q + ch] = static_cast<std::uint8_t>(std::min(255.0f, acc[3 * q + ch] / wsum[q] + 0.5f));
    std::uint64_t c = 0;
    for (std::size_t q = 3; q < out.size(); q += 4) c += out[q] != 0;
    std::lock_guard<std::mutex> lock(covered_m);
    covered += c;
  };
  // Strips in parallel batches, written in order.
  const int batch = std::max(1, o.threads);
  std::vector<std::vector<std::uint8_t>> bufs(batch);
  std::vector<std::uint8_t> rgb_out, mask_out;
  std::vector<double> placed_bottom(tiles.size());
  for (std::size_t i = 0; i < tiles.size(); ++i) placed_bottom[i] = placed[i].y1;
  for (int s0 = 0; s0 < strips; s0 += batch) {
    const int n = std::min(batch, strips - s0);
    parallelFor(static_cast<std::size_t>(n), n, [&](std::size_t k) { render(s0 + static_cast<int>(k), bufs[k]); });
    for (int k = 0; k < n; ++k) {
      const int r0 = (s0 + k) * strip, rows = std::min(strip, plan.height - r0);
      const std::size_t px = static_cast<std::size_t>(plan.width) * rows;
      rgb_out.resize(px * 3);
      mask_out.resize(px);
      for (std::size_t q = 0; q < px; ++q) {
        std::memcpy(&rgb_out[3 * q], &bufs[k][4 * q], 3);
        mask_out[q] = bufs[k][4 * q + 3];
      }
      writer.writeRows(r0, rows, rgb_out.data());
      writer.writeMaskRows(r0, rows, mask_out.data());
      cache.evictAbove(static_cast<double>(r0 + rows), placed_bottom);
      progress.add();
    }
  }
  if (o.overviews && !o.cog) writer.buildOverviews();
  writer.close();
  timings["mosaic_written"] = since();
  progress.finish();
  if (o.cog) {
    struct Remove {
      fs::path p;
      ~Remove() {
        std::error_code ec;
        fs::remove(p, ec);
      }
    } cleanup{tiff_path};
    AtomicOutput out(o.output, o.overwrite, "stitch");
    GDALDataset* src = static_cast<GDALDataset*>(GDALOpen(tiff_path.c_str(), GA_ReadOnly));
    GDALDriver* cog = GetGDALDriverManager()->GetDriverByName("COG");
    if (!src || !cog) throw Error("stitch", "COG driver unavailable");
    CPLStringList co;
    co.SetNameValue("COMPRESS", o.tiff.compress.c_str());
    co.SetNameValue("BLOCKSIZE", std::to_string(o.tiff.block_size).c_str());
    co.SetNameValue("NUM_THREADS", std::to_string(o.threads).c_str());
    if (o.tiff.compress == "DEFLATE" || o.tiff.compress == "ZSTD" || o.tiff.compress == "LZW") co.SetNameValue("PREDICTOR", "YES");
    co.SetNameValue("BIGTIFF", "IF_SAFER");
    clearGdalError();
    GDALDataset* dst = cog->CreateCopy(out.tempPath().c_str(), src, FALSE, co.List(), nullptr, nullptr);
    GDALClose(src);
    if (!dst) throwGdalError("stitch", "output " + o.output.string() + ": COG creation failed");
    GDALClose(dst);
    out.commit();
    timings["cog_written"] = since();
  }

  // Metres per pixel at the centre (geodesic, WGS84).
  double mpp_x = 0, mpp_y = 0;
  try {
    const CrsTransform to_ll(out_crs, Crs::fromEpsg(4326));
    const Vec2 c{plan.width / 2.0, plan.height / 2.0};
    const Vec2 a = to_ll.apply(out_gt.worldFromPixel(c)), bx = to_ll.apply(out_gt.worldFromPixel(c + Vec2{1, 0})),
               by = to_ll.apply(out_gt.worldFromPixel(c + Vec2{0, 1}));
    const auto& g = GeographicLib::Geodesic::WGS84();
    g.Inverse(a.y, a.x, bx.y, bx.x, mpp_x);
    g.Inverse(a.y, a.x, by.y, by.x, mpp_y);
  } catch (const Error&) {
  }
  for (const auto& [i, msg] : cache.bad()) skipped.push_back(msg);
  json inputs = json::array();
  for (std::size_t i = 0; i < tiles.size(); ++i)
    inputs.push_back({{"tile", tiles[i].name}, {"width", tiles[i].width}, {"height", tiles[i].height},
                      {"georeference", tiles[i].source}, {"crs", tiles[i].crs->name()},
                      {"placement", Placement::name(placed[i].kind)}});
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  json report = {{"tool", "cvml-stitch"},
                 {"output", o.output.string()},
                 {"inputs", inputs},
                 {"skipped", skipped},
                 {"grid", {{"crs", out_crs.name()}, {"epsg", out_crs.epsg() ? json(*out_crs.epsg()) : json(nullptr)}, {"width", plan.width},
                           {"height", plan.height}, {"geotransform", out_gt.toGdal()},
                           {"metres_per_pixel_at_centre", {mpp_x, mpp_y}}}},
                 {"resample", any_warp ? json({{"method", o.resample.empty() ? "bilinear" : o.resample},
                                               {"warp_error_px", o.warp_error_px}})
                                       : json(nullptr)},
                 {"blend", o.blend},
                 {"registration", reg},
                 {"gcp", gcp_report},
                 {"coverage", static_cast<double>(covered) / (static_cast<double>(plan.width) * plan.height)},
                 {"tile_decodes", cache.decodes()},
                 {"timings_s", timings},
                 {"seconds", secs}};
  writeFileAtomic(o.output.string() + ".json", report.dump(2) + "\n", o.overwrite, "stitch");
  return report;
}

}  // namespace cvml::geo
