#pragma once
// Heading-aligned satellite patches at camera poses, with the camera's exact pixel
// (Xia et al., ECCV 2022, Sec. 4.1: 800 x 800 px patches at 0.0924 m/px around RobotCar poses).
//
// Shrinking by k = source_size / patch_size > 1.5: a Gaussian prefilter of sigma = sqrt(k^2 - 1)/2
// map pixels (anti-aliasing) precedes the single bilinear interpolation.
//
// Frames. Map pixels: the mosaic's pixel frame, (0,0) the top-left corner of the top-left pixel,
// x right, y down (GDAL's). Patch pixels: the same convention in the output patch. The patch is
// the affine patch_from_map applied to the map:
//     patch = R(-theta) * (map - C) / k + (S/2, S/2)
// with C the patch centre in map pixels, k = source_size / patch_size map pixels per patch pixel,
// theta the rotation of the patch's "up" in the map, clockwise from map-up, and R(phi) the matrix
// [cos -sin; sin cos], which turns a y-down picture clockwise by phi. Patch pixel values are the
// map interpolated at the inverse transform of each patch pixel's centre.
//
// Headings. A pose's heading is a compass bearing relative to TRUE north; its direction in map
// pixels is found by projecting the pose and a point 1 m along the heading (on the WGS84
// ellipsoid) into the map: this applies the map CRS's grid convergence (0 for EPSG:3857, about
// +1.37 deg for UTM 30 at Oxford) and any rotation in the geotransform. heading_deg in the
// manifest is the camera heading in the patch, clockwise from patch-up (0 when aligned).

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "cvml/common/enum_names.hpp"
#include "cvml/data/poses.hpp"
#include "cvml/geo/affine.hpp"
#include "cvml/geo/crs.hpp"
#include "cvml/geo/raster.hpp"

namespace cvml::data {

enum class SampleMode {
  kTrain,        // centre = camera - random offset (see SamplerOptions), turned to the heading
  kTest,         // north-up windows of source_size px centred at map pixels (i, j) * source_size / 2,
                 // i, j >= 1 (50 % overlap); the closest centre to the camera, turned to the heading
                 // about itself (the seed's rule: the camera lies in the patch's central half)
  kOrientations  // centred on the camera, 16 patches with up at k * 22.5 deg clockwise from map-up
};
enum class EdgePolicy { kError, kSkip, kPad };
enum class OffsetDistribution { kSeed, kDisc };

// Their names (command line, manifests, reports): cvml/common/enum_names.hpp.
inline constexpr EnumNames<SampleMode, 3> kSampleModeNames{
    {{"train", SampleMode::kTrain}, {"test", SampleMode::kTest}, {"orientations", SampleMode::kOrientations}}};
inline constexpr EnumNames<EdgePolicy, 3> kEdgePolicyNames{
    {{"error", EdgePolicy::kError}, {"skip", EdgePolicy::kSkip}, {"pad", EdgePolicy::kPad}}};
inline constexpr EnumNames<OffsetDistribution, 2> kOffsetDistributionNames{
    {{"seed", OffsetDistribution::kSeed}, {"disc", OffsetDistribution::kDisc}}};

struct SamplerOptions {
  int source_size = 800;  // map pixels the patch spans (800 = 73.92 m at Oxford, zoom 20)
  int patch_size = 800;   // output pixels (e.g. 512: resized in the same interpolation)
  SampleMode mode = SampleMode::kTrain;
  // Train mode: camera offset from the patch centre, in SOURCE pixels: angle ~ U(0, 2 pi) and
  // radius ~ U(0, max_offset_px) (the seed's), or uniform over the disc of that radius.
  OffsetDistribution offset_distribution = OffsetDistribution::kSeed;
  double max_offset_px = 282.842712474619;  // 200 * sqrt(2)
  EdgePolicy edge = EdgePolicy::kError;     // patches leaving the map or touching nodata
  std::uint64_t seed = 42;
  void check() const;  // throws cvml::Error("sample", ...)
};

// One patch's geometry.
struct PatchGeometry {
  geo::Affine2 patch_from_map;
  geo::Vec2 cam_map;       // camera in map pixels
  geo::Vec2 cam_patch;     // camera in patch pixels
  double heading_deg = 0;  // camera heading in the patch, clockwise from up, (-180, 180]
  double theta_deg = 0;    // patch up in the map, clockwise from map-up
  double mpp = 0;          // metres per patch pixel at the camera
  int orientation = -1;    // orientations mode: k (patch rotated by k * 22.5 deg), else -1
  int heading_class = -1;  // orientations mode: round(camera heading in the map / 22.5) mod 16
};

class PatchSampler {
 public:
  PatchSampler(const geo::RasterReader& map, const geo::Crs& pose_crs, const SamplerOptions& options);
  ~PatchSampler();

  // The camera in map pixels and its heading there (clockwise from map-up, deg), metres per map
  // pixel at the camera. Not thread-safe (PROJ objects): call from one thread.
  struct MapPose {
    geo::Vec2 px;
    double heading_deg;
    double metres_per_px;
  };
  MapPose toMap(const Pose& pose) const;

  // The patches of one pose: 1 (train, test) or 16 (orientations). `index` keys the random
  // offset: the same (seed, index) gives the same patch whatever else is sampled.
  std::vector<PatchGeometry> geometries(const MapPose& pose, std::size_t index) const;

  // One-time preparation with `threads` threads: decode the map into memory when it fits the
  // reader's cache and, for shrinking patches, prefilter it. Optional (warp() does it lazily on
  // one thread otherwise); call before starting workers.
  void prepare(int threads) const;

  // The prefilter of prepare() written into caller-owned memory (width*height*4 bytes, the map's
  // wholeRgbx() layout), e.g. shared with other processes; false (nothing written) when this
  // sampler does not prefilter (shrink <= 1.5x) or the map is not in memory.
  bool prefilterInto(std::uint8_t* rgbx, int threads) const;
  // Uses such a prefiltered copy instead of computing one (it must outlive the sampler).
  void adoptPrefiltered(const std::uint8_t* rgbx) const;
  bool prefilters() const { return static_cast<double>(options_.source_size) / options_.patch_size > 1.5; }

  // Warps one patch into rgb (patch_size^2 * 3 bytes). Returns the number of patch pixels that
  // had no valid map data (outside the map or nodata; those are black). Thread-safe.
  std::size_t warp(const PatchGeometry& g, std::uint8_t* rgb) const;

  const SamplerOptions& options() const { return options_; }

 private:
  const geo::RasterReader& map_;
  SamplerOptions options_;
  std::unique_ptr<geo::CrsTransform> to_wgs84_, wgs84_to_map_;
  // With an in-memory map and a shrink > 1.5x, the prefilter is applied once to the whole map
  // (it is linear and shift-invariant) instead of to every patch's window.
  struct Prefiltered;
  std::unique_ptr<Prefiltered> prefiltered_;
  void prefilterWhole(const std::uint8_t* whole, std::uint8_t* out, int threads) const;
  void ensurePrefiltered(const std::uint8_t* whole, int threads) const;  // once, into prefiltered_
};

// 64-bit XXH3 of the patch pixels (RGB bytes, row-major) -- the manifest's checksum; `xxhsum -H3`
// of the raw bytes gives the same value.
std::uint64_t patchChecksum(const std::uint8_t* rgb, std::size_t bytes);

}  // namespace cvml::data
