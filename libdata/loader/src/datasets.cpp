#include "cvml/loader/datasets.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <list>
#include <mutex>
#include <opencv2/core.hpp>
#include <thread>
#include <unordered_map>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/image_io.hpp"
#include "cvml/data/robotcar.hpp"

namespace fs = std::filesystem;

namespace cvml::loader {

// ---------------------------------------------------------------- images and targets

Storage parseStorage(const std::string& s) {
  if (s == "uint8") return Storage::kUInt8;
  if (s == "float32") return Storage::kFloat32;
  throw Error("loader", "unknown storage '" + s + "' (uint8 | float32)");
}
Normalization parseNormalization(const std::string& s) {
  if (s == "imagenet") return Normalization::kImageNet;
  if (s == "caffe-bgr") return Normalization::kCaffeBgr;
  throw Error("loader", "unknown normalisation '" + s + "' (imagenet | caffe-bgr)");
}

NormCoefficients normCoefficients(Normalization n) {
  NormCoefficients c{};
  if (n == Normalization::kImageNet) {
    constexpr float mean[3] = {0.485f, 0.456f, 0.406f}, stdev[3] = {0.229f, 0.224f, 0.225f};
    for (int i = 0; i < 3; ++i) {
      c.order[i] = i;
      c.scale[i] = 1.0f / (255.0f * stdev[i]);
      c.offset[i] = -mean[i] / stdev[i];
    }
  } else {
    constexpr float mean_bgr[3] = {103.939f, 116.779f, 123.68f};
    for (int i = 0; i < 3; ++i) {
      c.order[i] = 2 - i;
      c.scale[i] = 1.0f;
      c.offset[i] = -mean_bgr[i];
    }
  }
  return c;
}

std::vector<std::int64_t> imageShape(int width, int height, const ImageFormat& fmt) {
  if (fmt.storage == Storage::kUInt8) return {height, width, 3};
  return {3, height, width};
}
DType imageDType(const ImageFormat& fmt) {
  return fmt.storage == Storage::kUInt8 ? DType::kUInt8 : DType::kFloat32;
}

void storeImage(const std::uint8_t* rgb, int width, int height, const ImageFormat& fmt, void* out) {
  const std::size_t n = static_cast<std::size_t>(width) * height;
  if (fmt.storage == Storage::kUInt8) {
    std::memcpy(out, rgb, n * 3);
    return;
  }
  const NormCoefficients c = normCoefficients(fmt.normalization);
  auto* f = static_cast<float*>(out);
  for (int ch = 0; ch < 3; ++ch) {
    float* plane = f + static_cast<std::size_t>(ch) * n;
    const std::uint8_t* src = rgb + c.order[ch];
    const float s = c.scale[ch], o = c.offset[ch];
    for (std::size_t i = 0; i < n; ++i) plane[i] = static_cast<float>(src[3 * i]) * s + o;
  }
}

void gaussianTarget(float* out, int size, double x, double y, double sigma_px) {
  // Separable: exp(-d^2 / 2 sigma^2) = gx(col) * gy(row), each at the cell centres (j + 0.5). Each
  // factor is taken relative to the grid's nearest centre (exp(-(d^2 - d_min^2) / 2 sigma^2), the
  // same after normalising), so a narrow sigma or a camera outside the grid (a semi-positive's)
  // cannot underflow every cell to 0.
  std::vector<double> gx(static_cast<std::size_t>(size)), gy(static_cast<std::size_t>(size));
  double sx = 0, sy = 0;
  const double k = -0.5 / (sigma_px * sigma_px);
  const auto nearest = [size](double v) { return std::clamp(std::floor(v), 0.0, size - 1.0) + 0.5; };
  const double dx0 = nearest(x) - x, dy0 = nearest(y) - y;
  for (int j = 0; j < size; ++j) {
    gx[j] = std::exp(k * ((j + 0.5 - x) * (j + 0.5 - x) - dx0 * dx0));
    gy[j] = std::exp(k * ((j + 0.5 - y) * (j + 0.5 - y) - dy0 * dy0));
    sx += gx[j];
    sy += gy[j];
  }
  if (!(sx > 0) || !(sy > 0))
    throw Error("loader", "the camera (" + formatDouble(x) + ", " + formatDouble(y) + ") lies too far outside the " +
                              std::to_string(size) + " px target");
  const double norm = 1.0 / (sx * sy);
  for (int i = 0; i < size; ++i)
    for (int j = 0; j < size; ++j)
      out[static_cast<std::size_t>(i) * size + j] = static_cast<float>(gy[i] * gx[j] * norm);
}

void gaussianTargetCells(float* out, int satellite_size, int subpixels, geo::Vec2 cam_px, double sigma_px) {
  const double k = subpixels;
  gaussianTarget(out, satellite_size * subpixels, cam_px.x * k, cam_px.y * k, sigma_px * k);
}

namespace {

std::vector<FieldSpec> commonFields(int ground_w, int ground_h, int sat, int target_subpixels, const ImageFormat& fmt) {
  const std::int64_t cells = static_cast<std::int64_t>(sat) * target_subpixels;
  return {{"ground", imageDType(fmt), imageShape(ground_w, ground_h, fmt)},
          {"satellite", imageDType(fmt), imageShape(sat, sat, fmt)},
          {"target", DType::kFloat32, {cells, cells}},
          {"cam", DType::kFloat32, {2}},
          {"heading", DType::kFloat32, {1}},
          {"mpp", DType::kFloat32, {1}},
          {"orientation", DType::kInt64, {1}},
          {"index", DType::kInt64, {1}}};
}
enum Field { kGround, kSatellite, kTarget, kCam, kHeading, kMpp, kOrientation, kIndex };

void storeScalars(const SampleOut& out, double cam_x, double cam_y, double heading, double mpp,
                  std::int64_t orientation, std::int64_t index) {
  out.as<float>(kCam)[0] = static_cast<float>(cam_x);
  out.as<float>(kCam)[1] = static_cast<float>(cam_y);
  out.as<float>(kHeading)[0] = static_cast<float>(heading);
  out.as<float>(kMpp)[0] = static_cast<float>(mpp);
  out.as<std::int64_t>(kOrientation)[0] = orientation;
  out.as<std::int64_t>(kIndex)[0] = index;
}

void checkImageSize(int w, int h, const char* what) {
  if (w < 8 || h < 8 || w > 8192 || h > 8192)
    throw Error("loader", std::string(what) + " size must be within 8 .. 8192 px");
}

void checkTarget(double sigma_px, int subpixels) {
  if (!(sigma_px >= 0)) throw Error("loader", "target sigma must be >= 0 px");
  if (subpixels < 1 || subpixels > kMaxTargetSubpixels)
    throw Error("loader", "the target's cells per pixel (target_subpixels) must be within 1 .. " +
                              std::to_string(kMaxTargetSubpixels));
}

std::vector<std::uint8_t>& scratch(int which, std::size_t bytes) {
  thread_local std::vector<std::uint8_t> buf[3];
  buf[which].resize(bytes);
  return buf[which];
}

}  // namespace

// ---------------------------------------------------------------- RobotCar

void RobotCarDatasetOptions::check() const {
  sampler.check();
  checkImageSize(ground_width, ground_height, "the ground image");
  if (root.empty()) throw Error("loader", "RobotCar: the split folder (root) is required");
  if (map.empty()) throw Error("loader", "RobotCar: the satellite map is required");
  checkTarget(target_sigma_px, target_subpixels);
}

namespace {
// The shared blob of a RobotCar dataset: this header, the map's CRS as WKT, every pose in map
// pixels, the decoded map (RGBX), its mask and its prefiltered copy. Offsets are from the start.
struct RobotCarBlobHeader {
  std::uint64_t magic = 0x63766D6C52434231ULL;  // "cvmlRCB1"
  std::int32_t width = 0, height = 0;
  double gt[6] = {};
  std::uint64_t wkt_off = 0, wkt_bytes = 0, poses_off = 0, poses = 0, rgbx_off = 0, mask_off = 0, pref_off = 0;
};
std::size_t align64(std::size_t v) {
  return (v + 63) / 64 * 64;
}
}  // namespace

struct RobotCarDataset::Attached {
  std::unique_ptr<geo::RasterReader> map;
  std::unique_ptr<data::PatchSampler> sampler;
  const data::PatchSampler::MapPose* poses = nullptr;
};

RobotCarDataset::RobotCarDataset(const RobotCarDatasetOptions& options) : o_(options) {
  o_.check();
  poses_ = data::readRobotCarSplitPoses(o_.root, o_.split);
  if (poses_.empty()) throw Error("loader", (o_.root / o_.split).string() + ": the split has no poses");
  if (o_.target_sigma_px == 0) o_.target_sigma_px = defaultTargetSigma(o_.sampler.patch_size);
}
RobotCarDataset::~RobotCarDataset() = default;

std::size_t RobotCarDataset::size() const {
  return poses_.size() * (o_.sampler.mode == data::SampleMode::kOrientations ? 16 : 1);
}

std::vector<FieldSpec> RobotCarDataset::fields() const {
  return commonFields(o_.ground_width, o_.ground_height, o_.sampler.patch_size, o_.target_subpixels, o_.format);
}

void RobotCarDataset::prepare(SharedBlob& shared) {
  const geo::RasterReader map(o_.map, "loader", std::size_t{64} << 20);
  const geo::Crs pose_crs = geo::Crs::fromEpsg(data::kRobotCarEpsg);
  const data::PatchSampler probe(map, pose_crs, o_.sampler);
  // Every pose in map pixels, checked once here (before any work) rather than in each worker.
  std::vector<data::PatchSampler::MapPose> mp(poses_.size());
  for (std::size_t i = 0; i < poses_.size(); ++i) {
    const data::Pose& p = poses_[i];
    mp[i] = probe.toMap(p);
    if (!(mp[i].px.x >= 0 && mp[i].px.y >= 0 && mp[i].px.x < map.width() && mp[i].px.y < map.height()))
      throw Error("loader", where(p.source, p.line) + ": pose (" + formatDouble(p.x) + ", " + formatDouble(p.y) +
                                ") is outside the map " + o_.map.string());
  }
  const std::string wkt = map.crs().wkt();
  RobotCarBlobHeader h;
  h.width = map.width();
  h.height = map.height();
  const auto gt = map.geoTransform().toGdal();
  std::copy(gt.begin(), gt.end(), h.gt);
  const std::size_t px = static_cast<std::size_t>(h.width) * h.height;
  h.wkt_off = align64(sizeof h);
  h.wkt_bytes = wkt.size();
  h.poses_off = align64(h.wkt_off + wkt.size());
  h.poses = mp.size();
  h.rgbx_off = align64(h.poses_off + mp.size() * sizeof mp[0]);
  std::size_t end = h.rgbx_off + px * 4;
  if (map.hasMask()) {
    h.mask_off = align64(end);
    end = h.mask_off + px;
  }
  if (probe.prefilters()) {
    h.pref_off = align64(end);
    end = h.pref_off + px * 4;
  }
  std::uint8_t* blob = shared.allocate(end);
  std::memcpy(blob, &h, sizeof h);
  std::memcpy(blob + h.wkt_off, wkt.data(), wkt.size());
  std::memcpy(blob + h.poses_off, mp.data(), mp.size() * sizeof mp[0]);
  // The workers are waiting for this: use every core.
  const int threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  map.decodeWholeInto(blob + h.rgbx_off, h.mask_off ? blob + h.mask_off : nullptr, threads);
  if (h.pref_off) {
    geo::RasterReader::InMemory view{o_.map,
                                     h.width,
                                     h.height,
                                     map.geoTransform(),
                                     wkt,
                                     blob + h.rgbx_off,
                                     h.mask_off ? blob + h.mask_off : nullptr};
    const geo::RasterReader mem(view);
    const data::PatchSampler s(mem, pose_crs, o_.sampler);
    s.prefilterInto(blob + h.pref_off, threads);
  }
}

void RobotCarDataset::attach(const std::uint8_t* shared, std::size_t bytes) {
  RobotCarBlobHeader h;
  if (!shared || bytes < sizeof h) throw Error("loader", "RobotCar: the shared map is missing");
  std::memcpy(&h, shared, sizeof h);
  if (h.magic != RobotCarBlobHeader{}.magic || h.poses != poses_.size())
    throw Error("loader", "RobotCar: the shared map does not belong to this dataset");
  a_ = std::make_unique<Attached>();
  geo::RasterReader::InMemory view;
  view.path = o_.map;
  view.width = h.width;
  view.height = h.height;
  view.world_from_pixel = geo::GeoTransform::fromGdal({h.gt[0], h.gt[1], h.gt[2], h.gt[3], h.gt[4], h.gt[5]});
  view.crs_wkt.assign(reinterpret_cast<const char*>(shared + h.wkt_off), h.wkt_bytes);
  view.rgbx = shared + h.rgbx_off;
  view.mask = h.mask_off ? shared + h.mask_off : nullptr;
  a_->map = std::make_unique<geo::RasterReader>(view);
  a_->sampler = std::make_unique<data::PatchSampler>(*a_->map, geo::Crs::fromEpsg(data::kRobotCarEpsg), o_.sampler);
  if (h.pref_off) a_->sampler->adoptPrefiltered(shared + h.pref_off);
  a_->poses = reinterpret_cast<const data::PatchSampler::MapPose*>(shared + h.poses_off);
}

data::PatchGeometry RobotCarDataset::geometry(std::size_t index, std::uint64_t epoch) const {
  if (!a_) throw Error("loader", "RobotCar: geometry() before attach()");
  if (index >= size()) throw Error("loader", "RobotCar: sample " + std::to_string(index) + " is outside the dataset");
  const bool orient = o_.sampler.mode == data::SampleMode::kOrientations;
  const std::size_t pose = orient ? index / 16 : index;
  const std::size_t key = static_cast<std::size_t>(epoch) * poses_.size() + pose;
  return a_->sampler->geometries(a_->poses[pose], key)[orient ? index % 16 : 0];
}

const geo::RasterReader& RobotCarDataset::map() const {
  if (!a_) throw Error("loader", "RobotCar: map() before attach()");
  return *a_->map;
}

void RobotCarDataset::sample(const SampleContext& ctx, const SampleOut& out) {
  if (!a_) throw Error("loader", "RobotCar: sample() before attach()");
  const bool orient = o_.sampler.mode == data::SampleMode::kOrientations;
  const data::Pose& p = poses_[orient ? ctx.index / 16 : ctx.index];
  // Train-mode offsets are keyed by (sampler seed, epoch * poses + pose): epoch 0 is exactly
  // cvml-sample --mode train with the same seed; each later epoch draws new offsets.
  const data::PatchGeometry g = geometry(ctx.index, ctx.epoch);
  const int S = o_.sampler.patch_size;
  auto& sat = scratch(0, static_cast<std::size_t>(S) * S * 3);
  const std::size_t invalid = a_->sampler->warp(g, sat.data());
  if (invalid && o_.sampler.edge != data::EdgePolicy::kPad)
    throw Error("loader", where(p.source, p.line) + ": the patch of pose (" + formatDouble(p.x) + ", " +
                              formatDouble(p.y) + ") leaves the map or meets nodata (" + std::to_string(invalid) +
                              " px; use edge pad)");
  storeImage(sat.data(), S, S, o_.format, out.field[kSatellite]);
  auto& ground = scratch(1, static_cast<std::size_t>(o_.ground_width) * o_.ground_height * 3);
  data::decodeInto(o_.root / p.ground, ground.data(), o_.ground_width, o_.ground_height, "loader");
  storeImage(ground.data(), o_.ground_width, o_.ground_height, o_.format, out.field[kGround]);
  gaussianTargetCells(out.as<float>(kTarget), S, o_.target_subpixels, g.cam_patch, o_.target_sigma_px);
  storeScalars(out, g.cam_patch.x, g.cam_patch.y, g.heading_deg, g.mpp, g.orientation,
               static_cast<std::int64_t>(ctx.index));
}

// ---------------------------------------------------------------- VIGOR

void VigorDatasetOptions::check() const {
  checkImageSize(pano_width, pano_height, "the panorama");
  checkImageSize(satellite_size, satellite_size, "the satellite image");
  if (root.empty() || split.empty()) throw Error("loader", "VIGOR: root and split are required");
  if (!(orientation_noise_deg >= 0 && orientation_noise_deg <= 180))
    throw Error("loader", "VIGOR: orientation noise must be within 0 .. 180 deg");
  checkTarget(target_sigma_px, target_subpixels);
  if (!(satellite_cache_mb >= 0 && satellite_cache_mb <= 1 << 20))
    throw Error("loader", "VIGOR: the satellite cache must be within 0 .. 1048576 MiB");
  if (all_pairs && semi_positives)
    throw Error("loader",
                "VIGOR: all_pairs (every pair in turn) and semi_positives (one at random) exclude each other");
  if (augment != VigorAugment::kNone && (orientations || all_pairs))
    throw Error("loader", "VIGOR: augmentation is for training; the orientation and all-pairs tests take none");
  if (augment == VigorAugment::kDihedral && pano_width % 4 != 0)
    throw Error("loader", "VIGOR: dihedral augmentation turns the panorama by quarter turns: its width (" +
                              std::to_string(pano_width) + " px) must be divisible by 4");
}

geo::Vec2 Dihedral::apply(geo::Vec2 p, double size) const {
  if (mirror) p.x = size - p.x;
  for (int t = 0; t < quarter_turns; ++t) p = {size - p.y, p.x};  // clockwise: top-left corner -> top-right
  return p;
}

int Dihedral::sourceColumn(int c, int width) const {
  // Turns shift the content right by q * W / 4; the mirror, applied first, reverses the columns.
  const int shifted = ((c - quarter_turns * (width / 4)) % width + width) % width;
  return mirror ? width - 1 - shifted : shifted;
}

// Least recently used first out; a mutex because the in-process loader (workers = 0) may be driven
// from any thread. Each worker fills its own after the fork.
struct VigorDataset::SatelliteCache {
  std::size_t capacity = 0;
  std::mutex mutex;
  std::list<std::pair<std::string, std::vector<std::uint8_t>>> order;  // most recent first
  std::unordered_map<std::string, decltype(order)::iterator> where;
  CacheStats stats;

  // Copies the image into `out` and returns true when it is held.
  bool get(const std::string& key, std::vector<std::uint8_t>& out) {
    std::lock_guard lock(mutex);
    const auto it = where.find(key);
    if (it == where.end()) {
      ++stats.misses;
      return false;
    }
    ++stats.hits;
    order.splice(order.begin(), order, it->second);
    std::memcpy(out.data(), it->second->second.data(), out.size());
    return true;
  }
  void put(const std::string& key, const std::vector<std::uint8_t>& image) {
    if (image.size() > capacity) return;
    std::lock_guard lock(mutex);
    if (where.count(key)) return;
    while (stats.bytes + image.size() > capacity) {
      stats.bytes -= order.back().second.size();
      where.erase(order.back().first);
      order.pop_back();
    }
    order.emplace_front(key, image);
    where[key] = order.begin();
    stats.bytes += image.size();
  }
};

VigorDataset::~VigorDataset() = default;

VigorDataset::CacheStats VigorDataset::cacheStats() const {
  std::lock_guard lock(cache_->mutex);
  CacheStats s = cache_->stats;
  s.images = cache_->order.size();
  return s;
}

VigorDataset::VigorDataset(const VigorDatasetOptions& options)
    : o_(options), cache_(std::make_unique<SatelliteCache>()) {
  o_.check();
  if (o_.target_sigma_px == 0) o_.target_sigma_px = defaultTargetSigma(o_.satellite_size);
  cache_->capacity = static_cast<std::size_t>(o_.satellite_cache_mb * 1024 * 1024);
  const auto lines = data::readVigorSplitFile(o_.split);
  if (lines.empty()) throw Error("loader", o_.split.string() + ": the split file has no lines");
  // Each line's city: cvml-split's samples.csv beside the split, else the one city given.
  std::unordered_map<std::string, std::string> city_of;
  const fs::path samples = data::vigorSamplesPath(o_.split);
  if (fs::is_regular_file(samples)) {
    for (const data::VigorSample& row : data::readVigorSamplesCsv(samples)) city_of.emplace(row.panorama, row.city);
  } else if (o_.city.empty()) {
    throw Error("loader", o_.split.string() + ": no " + samples.filename().string() +
                              " beside it gives each line's city; name the city");
  }
  for (const auto& l : lines) {
    Entry e;
    e.line = l;
    if (city_of.empty()) {
      e.city = o_.city;
    } else {
      const auto it = city_of.find(l.panorama);
      if (it == city_of.end())
        throw Error("loader", where(o_.split, l.line) + ": panorama " + l.panorama + " is not in " + samples.string());
      e.city = it->second;
    }
    const data::VigorCity* c = data::findVigorCity(e.city);
    if (!c) throw Error("loader", where(o_.split, l.line) + ": unknown VIGOR city '" + e.city + "'");
    e.mpp640 = o_.labels == data::VigorLabels::kCorrected ? c->metres_per_pixel : data::kVigorOriginalMetresPerPixel;
    entries_.push_back(std::move(e));
  }
}

std::size_t VigorDataset::size() const {
  return entries_.size() * (o_.all_pairs ? 4 : 1) * (o_.orientations ? 16 : 1);
}

VigorDataset::Where VigorDataset::locate(std::size_t index) const {
  const std::size_t per_pair = o_.orientations ? 16 : 1, pairs = o_.all_pairs ? 4 : 1;
  Where w;
  w.line = index / (per_pair * pairs);
  w.pair = static_cast<int>((index / per_pair) % pairs);
  w.k = o_.orientations ? static_cast<int>(index % 16) : -1;
  return w;
}

std::vector<FieldSpec> VigorDataset::fields() const {
  return commonFields(o_.pano_width, o_.pano_height, o_.satellite_size, o_.target_subpixels, o_.format);
}

void VigorDataset::sample(const SampleContext& ctx, const SampleOut& out) {
  const Where w = locate(ctx.index);
  const int k = w.k;
  const Entry& e = entries_[w.line];
  Pcg32 rng = ctx.rng();
  const int pair = o_.all_pairs ? w.pair : o_.semi_positives ? static_cast<int>(rng.uniformInt(4)) : 0;
  double angle = 0;  // circular shift of the panorama, degrees (content moves right for > 0)
  if (k >= 0)
    angle = k * 22.5;
  else if (o_.orientation_noise_deg > 0)
    angle = rng.uniform(-o_.orientation_noise_deg, o_.orientation_noise_deg);
  Dihedral g;
  if (o_.augment != VigorAugment::kNone) {
    g.mirror = rng.uniformInt(2) == 1;
    if (o_.augment == VigorAugment::kDihedral) g.quarter_turns = static_cast<int>(rng.uniformInt(4));
  }
  const int W = o_.pano_width, H = o_.pano_height, S = o_.satellite_size;
  const int shift = static_cast<int>(std::lround(angle / 360.0 * W));
  const fs::path city_dir = o_.root / e.city;
  auto& pano = scratch(0, static_cast<std::size_t>(W) * H * 3);
  data::decodeInto(city_dir / "panorama" / e.line.panorama, pano.data(), W, H, "loader");
  if (g.mirror || g.quarter_turns != 0 || shift % W != 0) {
    // The symmetry, then the noise's circular shift: out[c] = pano[g.sourceColumn((c - shift) mod W)].
    // The centre column then shows bearing -angle in the (turned) image's frame: see VigorAugment.
    auto& moved = scratch(2, pano.size());
    std::vector<int> from(static_cast<std::size_t>(W));
    for (int c = 0; c < W; ++c) from[c] = g.sourceColumn(((c - shift) % W + W) % W, W);
    for (int r = 0; r < H; ++r) {
      const std::uint8_t* src = pano.data() + static_cast<std::size_t>(r) * W * 3;
      std::uint8_t* dst = moved.data() + static_cast<std::size_t>(r) * W * 3;
      for (int c = 0; c < W; ++c) std::memcpy(dst + 3 * c, src + 3 * from[c], 3);
    }
    storeImage(moved.data(), W, H, o_.format, out.field[kGround]);
  } else {
    storeImage(pano.data(), W, H, o_.format, out.field[kGround]);
  }
  const data::VigorPair& p = e.line.pairs[static_cast<std::size_t>(pair)];
  auto& sat = scratch(1, static_cast<std::size_t>(S) * S * 3);
  const fs::path sat_path = city_dir / "satellite" / p.satellite;
  if (!cache_->get(sat_path.string(), sat)) {
    data::decodeInto(sat_path, sat.data(), S, S, "loader");
    cache_->put(sat_path.string(), sat);
  }
  if (g.mirror || g.quarter_turns != 0) {
    // Through a copy and back into sat's buffer (same size and type: OpenCV writes in place).
    static constexpr cv::RotateFlags kTurn[] = {cv::ROTATE_90_CLOCKWISE, cv::ROTATE_180,
                                                cv::ROTATE_90_COUNTERCLOCKWISE};
    cv::Mat image(S, S, CV_8UC3, sat.data()), work;
    if (g.mirror)
      cv::flip(image, work, 1);
    else
      image.copyTo(work);
    if (g.quarter_turns)
      cv::rotate(work, image, kTurn[g.quarter_turns - 1]);
    else
      work.copyTo(image);
  }
  storeImage(sat.data(), S, S, o_.format, out.field[kSatellite]);
  const double scale = static_cast<double>(S) / data::kVigorSatelliteSizePx;
  const geo::Vec2 cam = g.apply(data::panoPixelInSatellite(p), data::kVigorSatelliteSizePx);
  gaussianTargetCells(out.as<float>(kTarget), S, o_.target_subpixels, scale * cam, o_.target_sigma_px);
  const double shown = shift * 360.0 / W;  // the shift actually applied (whole columns)
  const double heading = std::fmod(360.0 - std::fmod(shown, 360.0), 360.0);
  storeScalars(out, cam.x * scale, cam.y * scale, heading, e.mpp640 / scale, k, static_cast<std::int64_t>(ctx.index));
}

}  // namespace cvml::loader
