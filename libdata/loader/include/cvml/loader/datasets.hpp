#pragma once
// The two datasets of the paper (Xia et al., ECCV 2022, Sec. 4.1) as loader Datasets.
//
// Fields of one sample (names as the trainer reads them):
//   ground     image; kUInt8 storage: [H, W, 3] RGB as decoded; kFloat32: [3, H, W] normalised
//   satellite  image; same layout, [S, S]
//   target     float32 [k S, k S]: the Gaussian around the camera pixel (sigma = 4 px at S = 512,
//              scaled with S), normalised to sum 1 -- the paper's smoothed one-hot target -- on a
//              grid of cells of 1 / k satellite px (target_subpixels k, for a heat map of k S x
//              k S cells; k = 1 the paper's): the camera at k cam cells, sigma k sigma cells
//   cam        float32 [2]: the camera in satellite pixels (x right, y down, pixel-corner frame:
//              (0,0) = top-left corner of the top-left pixel)
//   heading    float32 [1]: degrees. RobotCar: the camera heading in the patch, clockwise from
//              patch-up (0 = aligned, as cvml-sample's manifest). VIGOR: the compass bearing of the
//              panorama's centre column after any circular shift (0 = north, clockwise; with
//              augmentation, from the augmented image's up direction)
//   mpp        float32 [1]: metres per satellite pixel at the camera
//   orientation int64 [1]: k of a k * 22.5 deg orientation-test sample, else -1
//   index      int64 [1]: the dataset index of the sample
//
// Storage: float32 (the default) normalises in the workers, so the trainer gets tensors it feeds
// to the network as they are (0.1 ms per batch on its side); uint8 moves 4x fewer bytes through
// shared memory but leaves the normalisation to the trainer (train::normaliseImages), which
// bench/loader measured at 22-84 ms per batch of 8 on 2 cores, on the trainer's critical path, for
// at most 6 % more worker throughput. See README for the figures.

#include <array>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "cvml/data/poses.hpp"
#include "cvml/data/sampler.hpp"
#include "cvml/data/vigor.hpp"
#include "cvml/loader/dataset.hpp"

namespace cvml::loader {

enum class Storage { kUInt8, kFloat32 };
enum class Normalization {
  kImageNet,  // (x / 255 - mean) / std, RGB; mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225)
  kCaffeBgr   // channels in B, G, R order minus (103.939, 116.779, 123.68): VGG16's Caffe convention
};
Storage parseStorage(const std::string& s);              // "uint8" | "float32"
Normalization parseNormalization(const std::string& s);  // "imagenet" | "caffe-bgr"

struct ImageFormat {
  Storage storage = Storage::kFloat32;
  Normalization normalization = Normalization::kImageNet;  // applied to float32 storage here, to uint8 by the trainer
};

// Per-channel scale and offset of a normalisation: value = raw * scale[c] + offset[c], where c is
// the OUTPUT channel and raw the RGB byte of channel order[c] (order = {0,1,2} or {2,1,0}).
struct NormCoefficients {
  std::array<int, 3> order;
  std::array<float, 3> scale, offset;
};
NormCoefficients normCoefficients(Normalization n);

// Writes an RGB interleaved image as the field's storage (uint8 HWC copy, or float32 CHW normalised).
void storeImage(const std::uint8_t* rgb, int width, int height, const ImageFormat& fmt, void* out);
std::vector<std::int64_t> imageShape(int width, int height, const ImageFormat& fmt);
DType imageDType(const ImageFormat& fmt);

// The Gaussian target on an S x S grid around (x, y) (pixel-corner frame), sum 1.
void gaussianTarget(float* out, int size, double x, double y, double sigma_px);
inline double defaultTargetSigma(int size) {
  return 4.0 * size / 512.0;
}
// The target of a sample on the grid of target_subpixels k: size S k, camera and sigma in cells of
// 1 / k px (cam_px and sigma_px in satellite pixels).
void gaussianTargetCells(float* out, int satellite_size, int subpixels, geo::Vec2 cam_px, double sigma_px);
inline constexpr int kMaxTargetSubpixels = 8;

// ---------------------------------------------------------------- RobotCar

struct RobotCarDatasetOptions {
  std::filesystem::path root;      // an Oxford_split-style folder (lists, yaw .npy, <date>/ground/ images)
  std::string split = "training";  // training | validation | test1 | test2 | test3
  std::filesystem::path map;       // the satellite mosaic (GeoTIFF), read once into shared memory
  // Patch geometry, as cvml-sample: mode kTrain gives a new random offset every epoch (epoch 0's
  // equal cvml-sample --mode train --seed sampler.seed), kTest the fixed 50 %-overlap grid,
  // kOrientations 16 samples per pose (k * 22.5 deg). source 800 px -> patch_size network pixels.
  data::SamplerOptions sampler = [] {
    data::SamplerOptions s;
    s.patch_size = 512;
    return s;
  }();
  int ground_width = 231, ground_height = 154;  // the seed's RobotCar input size
  ImageFormat format;
  double target_sigma_px = 0;  // 0 = defaultTargetSigma(patch_size)
  int target_subpixels = 1;    // k: the target on k S x k S cells of 1 / k px (1 .. kMaxTargetSubpixels)
  void check() const;          // throws cvml::Error("loader", ...)
};

class RobotCarDataset : public Dataset {
 public:
  // Reads the list and yaw file (no GDAL here: see dataset.hpp).
  explicit RobotCarDataset(const RobotCarDatasetOptions& options);
  ~RobotCarDataset() override;
  std::size_t size() const override;
  std::vector<FieldSpec> fields() const override;
  void prepare(SharedBlob& shared) override;
  void attach(const std::uint8_t* shared, std::size_t bytes) override;
  void sample(const SampleContext& ctx, const SampleOut& out) override;
  const std::vector<data::Pose>& poses() const { return poses_; }
  // The patch geometry of a sample (epoch as in SampleContext) and the mosaic it is cut from; both
  // need this process to be attached (a loader with workers = 0, or inside a worker).
  data::PatchGeometry geometry(std::size_t index, std::uint64_t epoch) const;
  const geo::RasterReader& map() const;

 private:
  RobotCarDatasetOptions o_;
  std::vector<data::Pose> poses_;
  struct Attached;
  std::unique_ptr<Attached> a_;
};

// ---------------------------------------------------------------- VIGOR

// Training augmentation by the symmetries of the square (the dihedral group D4). A north-up
// satellite image and a panorama whose centre column looks north (column c at compass bearing
// ((c + 0.5) / W - 0.5) * 360 deg, clockwise) stay a consistent pair when the image is mirrored
// left-right and/or turned by q quarter turns clockwise, provided the panorama follows: mirrored
// about its centre (column c <- W - 1 - c) and circularly shifted by q * W / 4 columns to the
// right, so that a point at image bearing b from the camera is still seen in the column of b. The
// camera pixel moves with the image (x -> S - x, then (x, y) -> (S - y, x) per turn). Exact: no
// resampling, the pair shows the same world, mirrored and turned. Bearings of the sample (its
// heading field) are then measured from the new image's up direction.
enum class VigorAugment {
  kNone,
  kMirror,   // mirrored or not, at random
  kDihedral  // any of the 8 symmetries, at random (needs the panorama width divisible by 4)
};
inline constexpr EnumNames<VigorAugment, 3> kVigorAugmentNames{
    {{"none", VigorAugment::kNone}, {"mirror", VigorAugment::kMirror}, {"dihedral", VigorAugment::kDihedral}}};

// One symmetry: mirror (left-right, applied first), then quarter_turns clockwise.
struct Dihedral {
  bool mirror = false;
  int quarter_turns = 0;  // 0..3
  // A point in the pixel-corner frame of an S x S image (x right, y down).
  geo::Vec2 apply(geo::Vec2 p, double size) const;
  // The panorama column (0..W-1) whose content lands in column c (W divisible by 4 for turns).
  int sourceColumn(int c, int width) const;
};

struct VigorDatasetOptions {
  std::filesystem::path root;   // the VIGOR folder: <City>/panorama/, <City>/satellite/
  std::filesystem::path split;  // a 13-field split file (VIGOR's, or cvml-split's train/val/test.txt)
  // The city of every line: from <split stem>.samples.csv beside the file (cvml-split writes it)
  // when present, else this one city for all lines.
  std::string city;
  data::VigorLabels labels = data::VigorLabels::kCorrected;  // per-city m/px, or VIGOR's original 0.114
  bool semi_positives = false;       // training: the positive or one of the 3 semi-positives at random
  double orientation_noise_deg = 0;  // circular shift of the panorama by U(-x, x) degrees
  // Training augmentation (see VigorAugment), drawn per sample from its (seed, epoch, index)
  // stream after the pair and the noise; not allowed with orientations or all_pairs (tests).
  VigorAugment augment = VigorAugment::kNone;
  bool orientations = false;  // the orientation test: 16 samples per line, shifted by k * 22.5 deg
  // Evaluation on positives + semi-positives: 4 samples per line (its positive, then its three
  // semi-positives in the file's order) instead of the positive alone. Sample index =
  // (line * 4 + pair) * (orientations ? 16 : 1) + k.
  bool all_pairs = false;
  int pano_width = 640, pano_height = 320;
  int satellite_size = 512;  // the satellite image, resized from 640 px
  ImageFormat format;
  double target_sigma_px = 0;  // 0 = defaultTargetSigma(satellite_size)
  int target_subpixels = 1;    // k: the target on k S x k S cells of 1 / k px (1 .. kMaxTargetSubpixels)
  // Decoded satellite images (S x S RGB, before any augmentation) kept per process, least recently
  // used dropped first, up to this many MiB (0 = none). Worth it where images repeat within an
  // epoch: cvml-synth's dense cities (tens of panoramas per image) or semi-positives; VIGOR's own
  // split reuses each image about twice. Bytes are the same with or without it.
  double satellite_cache_mb = 0;
  void check() const;
};

class VigorDataset : public Dataset {
 public:
  explicit VigorDataset(const VigorDatasetOptions& options);
  ~VigorDataset() override;
  std::size_t size() const override;
  std::vector<FieldSpec> fields() const override;
  void sample(const SampleContext& ctx, const SampleOut& out) override;

  struct Entry {
    data::VigorLine line;
    std::string city;
    double mpp640 = 0;  // the city's m/px at 640 px
  };
  const std::vector<Entry>& entries() const { return entries_; }
  // The line and pair (0 = positive) of a sample index, and its orientation k (-1 when none).
  struct Where {
    std::size_t line;
    int pair, k;
  };
  Where locate(std::size_t index) const;
  // This process's satellite cache (see VigorDatasetOptions::satellite_cache_mb).
  struct CacheStats {
    std::size_t hits = 0, misses = 0, images = 0, bytes = 0;
  };
  CacheStats cacheStats() const;

 private:
  VigorDatasetOptions o_;
  std::vector<Entry> entries_;
  struct SatelliteCache;
  std::unique_ptr<SatelliteCache> cache_;
};

}  // namespace cvml::loader
