#pragma once
// Deterministic VIGOR split generation (`cvml-split vigor`).
//
// Settings written (each only when the chosen cities allow it):
//   same_area/{train,val,test}.txt  every city; train+val from same_area_balanced_train, test from
//                                   same_area_balanced_test
//   cross_area/{train,val,test}.txt train+val from pano_label_balanced of New York + Seattle, test
//                                   from pano_label_balanced of San Francisco + Chicago
//   tuning/{train,val}.txt          New York's same_area_balanced_train only
// Lines are VIGOR's own 13-field lines, byte for byte as read, so the seed's readers parse them.
// Validation = ceil(0.2 * n) of the training panoramas (one per line), concatenated in city order
// (the order of `cities`, default New York, Seattle, San Francisco, Chicago).
//   kOwn  (default): Pcg32(seed, stream 0x5eed5) shuffles 0..n-1; the first n_val indices are the
//         validation set; both sides keep the input order.
//   kSeed: sklearn's train_test_split(lines, test_size=0.2, random_state=seed) -- the seed's
//         membership and order (see numpy_random.hpp); use seed 42 for the published split.

#include <cstdint>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cvml/common/enum_names.hpp"
#include "cvml/data/vigor.hpp"

namespace cvml::splits {

using Labels = data::VigorLabels;
enum class ValAlgorithm { kOwn, kSeed };
enum class SampleKinds { kPositives, kAll };
// Their names on the command line and in manifest.json's settings.
inline constexpr const EnumNames<Labels, 2>& kLabelsNames = data::kVigorLabelsNames;
inline constexpr EnumNames<ValAlgorithm, 2> kValAlgorithmNames{
    {{"own", ValAlgorithm::kOwn}, {"seed", ValAlgorithm::kSeed}}};
inline constexpr EnumNames<SampleKinds, 2> kSampleKindsNames{
    {{"positives", SampleKinds::kPositives}, {"all", SampleKinds::kAll}}};

struct VigorSplitOptions {
  std::filesystem::path root;          // VIGOR folder: holds splits/<City>/ (or <City>/ directly)
  std::filesystem::path output;        // output folder, created atomically
  std::vector<std::string> cities;     // default: all four in the seed's order
  Labels labels = Labels::kCorrected;  // *__corrected.txt (per-city m/px) or the original files (0.114)
  ValAlgorithm algorithm = ValAlgorithm::kOwn;
  SampleKinds samples = SampleKinds::kPositives;  // what samples.csv lists and the counts report
  std::uint64_t seed = 42;
  double val_fraction = 0.2;  // validation share of the training panoramas, (0, 1)
  bool check_images = false;  // every referenced panorama/satellite image must exist
  bool lenient = false;       // geometry violations warn instead of failing
  bool overwrite = false;
  double positive_slack_px = 3.0;  // positives: |r|,|c| <= 160*0.114/mpp + this
  double name_tolerance_px = 8.0;  // |offset - offset implied by the names| <= this

  // Throws cvml::Error("split", ...) naming the violated constraint.
  void check() const;
};

struct VigorSplitResult {
  nlohmann::json manifest;  // as written to OUT/manifest.json
  std::size_t warnings = 0;
};

// Reads, checks, splits and writes; returns the manifest. Nothing is left at `output` on error.
VigorSplitResult runVigorSplit(const VigorSplitOptions& options);

struct VerifyReport {
  std::vector<std::string> differences;  // empty when everything matches
};
// Re-hashes the inputs and outputs listed in a manifest and regenerates the split from the
// manifest's options into a temporary folder, comparing bytes. `root_override` replaces the
// recorded root when the data moved. The manifest is a cvml/common/report.hpp report; an input
// name that is not valid UTF-8 is refused when writing it (JSON cannot hold it exactly).
VerifyReport verifySplit(const std::filesystem::path& manifest_path, const std::filesystem::path& root_override = {});

}  // namespace cvml::splits
