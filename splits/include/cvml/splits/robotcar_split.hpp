#pragma once
// RobotCar splits (`cvml-split robotcar`): the seed's list files from per-traversal pose tracks,
// and statistics of existing lists (the real Oxford_split release).
//
// Traversal CSV (one file per date, <date>.csv, as cvml-synth writes under robotcar/traversals/):
//   timestamp_us,easting,northing,yaw_rad[,...]
// with UTM 30U metres and the robotcar yaw convention (0 = west, clockwise, radians; see
// cvml/data/robotcar.hpp). Rows may come in any order; they are sorted by timestamp.
//
// Selection: along each traversal in time order, the first pose is kept, then every pose at least
// min_spacing_m (straight-line distance) from the last kept one -- the seed's ~5 m lists.
// Outputs (in OUT): training.txt, validation.txt, test1_j.txt ... testK_j.txt (test roles in the
// order given), lookup_training.txt, lookup_validation.txt, lookup_test.txt, train_yaw.npy,
// val_yaw.npy, test_yaw.npy (test = test1 + ... + testK in that order), manifest.json. Lines are
// in time order within a traversal, traversals in the order given.

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

namespace cvml::splits {

enum class RobotCarRole { kTraining, kValidation, kTest };

struct RobotCarSplitOptions {
  std::filesystem::path traversals;  // folder of <date>.csv
  std::filesystem::path output;
  std::vector<std::pair<std::string, RobotCarRole>> roles;  // date -> role, in output order
  double min_spacing_m = 5.0;
  bool overwrite = false;
  void check() const;  // throws cvml::Error("split", ...)
};

nlohmann::json runRobotCarSplit(const RobotCarSplitOptions& options);

// Statistics of a folder of seed-format lists: counts per list, yaw-file lengths, traversals
// per list (disjoint between lists: a violation throws), spacing between consecutive poses in
// time order (when lookup files give the timestamps) or nearest neighbours otherwise.
nlohmann::json robotCarListStats(const std::filesystem::path& lists_dir, double min_spacing_m = 5.0);

// Parses "DATE=ROLE" with ROLE training|train|validation|val|test.
std::pair<std::string, RobotCarRole> parseRobotCarRole(const std::string& text);

}  // namespace cvml::splits
