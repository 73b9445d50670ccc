#pragma once
// The jobs behind `cvml-sample`, apart from the patch geometry and warp (cvml/data/sampler.hpp):
// poses in, a folder of patches + manifest.csv + report.json out.
//
//   runSample(SampleRequest)   the tool's one entry point: which poses (a RobotCar split folder,
//                              a pose file, or VIGOR's split files), which CRS, which mode per split
//   runSampleJob(SampleJob)    one list of poses against one map -> one folder
//   runVigorSampleJob(...)     VIGOR's pairs (no map: the satellite images are the patches)
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "cvml/data/poses.hpp"
#include "cvml/data/sampler.hpp"
#include "cvml/data/vigor.hpp"
#include "cvml/geo/crs.hpp"

namespace cvml::data {

// One list of poses -> patches (PNG) + manifest.csv + report.json in output_dir (created
// atomically). Rows follow the pose order; with threads > 1 the bytes are identical. report.json
// is a cvml/common/report.hpp report: inputs the map and the pose files, outputs manifest.csv
// (which holds every patch's checksum).
struct SampleJob {
  std::vector<Pose> poses;
  std::vector<std::filesystem::path> pose_files;  // the files `poses` were read from (for the report)
  geo::Crs pose_crs = geo::Crs::fromEpsg(32630);
  std::filesystem::path map;
  std::string map_sha256;  // the map's sha256 when the caller has it (several jobs, one map); "" = hashed here
  std::filesystem::path output_dir;
  SamplerOptions sampler;
  bool write_images = true;  // false: --dry-run (checksums still computed)
  bool overwrite = false;
  int threads = 1;
  std::string label = "sample";  // progress label
};
struct SampleReport {
  std::size_t poses = 0, patches = 0, skipped = 0, padded = 0;
};
SampleReport runSampleJob(const SampleJob& job);

// The manifest header (one row per patch).
inline constexpr const char* kManifestHeader =
    "ground,patch,cam_x,cam_y,heading_deg,mpp,pose_x,pose_y,map_x,map_y,m00,m01,m02,m10,m11,m12,seed,checksum";

// `cvml-sample --split vigor`: per city, the manifest of every panorama-satellite pair of the
// VIGOR split files (pano_label_balanced, or the same-area train + test files when absent):
//   OUT/<City>/manifest.csv  panorama,satellite,kind,cam_x,cam_y,mpp   (RFC 4180 quoting: VIGOR's
//                            panorama names hold commas)
// with kind positive|semi_positive, the camera pixel in the (optionally resized) satellite image
// (pixel-corner frame: x = (320 - c) * s, y = (320 + r) * s with s = resize / 640) and metres per
// pixel (city m/px / s). With resize > 0 and images, the resized satellite images are written to
// OUT/<City>/satellite/ (INTER_AREA).
// OUT/report.json: the common report (cvml/common/report.hpp), inputs the split files read
// (relative to root), outputs the per-city manifests (resized satellite images are counted per
// city under "resized_satellite_images", neither they nor their sources listed one by one).
struct VigorSampleJob {
  std::filesystem::path root;  // VIGOR folder (<City>/satellite/, splits/<City>/)
  std::filesystem::path output_dir;
  std::vector<std::string> cities;               // default: all four
  VigorLabels labels = VigorLabels::kCorrected;  // *__corrected.txt (per-city m/px) or the original (0.114)
  int resize = 0;                                // 0 = keep 640 px
  bool write_images = false;
  bool overwrite = false;
  int threads = 1;
};
std::size_t runVigorSampleJob(const VigorSampleJob& job);  // returns the number of rows

// What `cvml-sample` is asked, as a value (the tool parses its options into this and calls
// runSample; nothing else happens in main).
enum class PoseSource {
  kRobotCarSplit,  // the seed's Oxford_split folder under `root`: lists + yaw .npy, EPSG:32630
  kVigorSplit,     // VIGOR's split files under `root` (runVigorSampleJob; no map)
  kPoseFile,       // `poses`: .csv or .gpx (readPoseFile)
};
// The values of `--split` only: kPoseFile has no name (it is chosen by giving --poses).
inline constexpr EnumNames<PoseSource, 2> kPoseSplitNames{
    {{"robotcar", PoseSource::kRobotCarSplit}, {"vigor", PoseSource::kVigorSplit}}};
struct SampleRequest {
  PoseSource source = PoseSource::kRobotCarSplit;
  std::filesystem::path root;   // kRobotCarSplit, kVigorSplit
  std::filesystem::path poses;  // kPoseFile
  std::filesystem::path map;    // the mosaic (not for kVigorSplit)
  std::filesystem::path output;
  // kRobotCarSplit: the splits to cut, each into output/<split>/.
  std::vector<std::string> splits = {"training", "validation", "test1", "test2", "test3"};
  // Every split's mode; unset: train for "training", test for the other splits and pose files.
  std::optional<SampleMode> mode;
  // kPoseFile: the positions' CRS (empty: readPoseFile's default), the CSV heading convention and
  // unit (unset: radians for robotcar, degrees otherwise).
  std::string pose_crs;
  YawConvention yaw_convention = YawConvention::kCompass;
  std::optional<bool> heading_radians;
  // kVigorSplit.
  std::vector<std::string> cities;  // default: all four
  VigorLabels labels = VigorLabels::kCorrected;
  // The patch options; sampler.patch_size is set from `resize`.
  SamplerOptions sampler;
  int resize = 0;            // output patch size, px; 0 = unresized (sampler.source_size; VIGOR: 640)
  bool write_images = true;  // false: --dry-run
  bool overwrite = false;
  int threads = 1;
};
void runSample(const SampleRequest& request);

}  // namespace cvml::data
