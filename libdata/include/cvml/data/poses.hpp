#pragma once
// Camera poses for patch sampling, from the formats users have: the seed's RobotCar lists + yaw
// .npy files, a generic CSV, and GPX tracks.
//
// Every reader returns positions in its source CRS (x = easting or LONGITUDE, y = northing or
// latitude: traditional GIS order) and the heading as a COMPASS bearing in degrees relative to
// TRUE north (0 = north, clockwise). Converting to a map's pixel frame (grid convergence,
// geotransform rotation) is the sampler's job.

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "cvml/common/enum_names.hpp"

namespace cvml::data {

// Heading conventions of input files.
//   robotcar: 0 = heading west, clockwise seen from above (the real lists' yaw)
//   compass:  0 = north, clockwise
//   enu:      0 = east, counter-clockwise (the maths convention)
enum class YawConvention { kRobotCar, kCompass, kEnu };
inline constexpr EnumNames<YawConvention, 3> kYawConventionNames{
    {{"robotcar", YawConvention::kRobotCar}, {"compass", YawConvention::kCompass}, {"enu", YawConvention::kEnu}}};
YawConvention parseYawConvention(const std::string& name);  // throws cvml::Error("poses", ...)
// Compass degrees (true north, clockwise, in [0, 360)) of a heading given in `convention`;
// `radians` says the value's unit.
double compassDegrees(double value, YawConvention convention, bool radians);

struct Pose {
  std::string ground;        // ground image (relative path) or an identifier
  double x = 0.0, y = 0.0;   // position in the source CRS
  double heading_deg = 0.0;  // compass bearing, true north, clockwise, [0, 360)
  std::string source;        // file the pose came from
  std::size_t line = 0;      // 1-based line of the file (list line, CSV row, GPX <trkpt> tag)
};

// The seed's list + yaw file (radians, robotcar convention). Positions in EPSG:32630.
// Errors: missing files, length mismatch, non-finite or out-of-range yaw (file and line).
std::vector<Pose> readRobotCarPoses(const std::filesystem::path& list, const std::filesystem::path& yaw_npy);

// CSV with a header naming at least x, y, heading (and optionally ground), any order.
std::vector<Pose> readCsvPoses(const std::filesystem::path& csv, YawConvention convention, bool radians);

// GPX 1.0/1.1 track points (<trkpt lat= lon=>, read by expat: any namespace prefix, comments,
// CDATA); x = longitude, y = latitude (EPSG:4326). Within each track segment (<trkseg>; a <trk>
// without one is one segment): points closer than min_step_m to the previous kept point are
// dropped (a parked receiver's jitter gives no headings), and the heading of a point is the initial
// geodesic bearing to the next kept point (the last point: the bearing of arrival from the one
// before). Headings never cross a segment or track boundary; a segment that never moves min_step_m
// is left out with a warning. Errors name file:line (the line of the <trkpt> tag).
std::vector<Pose> readGpxPoses(const std::filesystem::path& gpx, double min_step_m = 1.0);

// A pose file, its reader chosen by the extension (case-insensitive):
//   .gpx  readGpxPoses; positions in EPSG:4326 unless `crs` names another;
//   .csv  readCsvPoses with `convention`, in radians when `radians` says so (default: radians for
//         the robotcar convention, degrees otherwise); positions in EPSG:32630 (the RobotCar zone)
//         unless `crs` names another.
// Anything else is refused naming the file (RobotCar lists go through readRobotCarSplitPoses).
struct PoseFile {
  std::vector<Pose> poses;
  std::string crs;  // the CRS of the positions, as given or defaulted ("EPSG:4326", ...)
};
PoseFile readPoseFile(const std::filesystem::path& path, const std::string& crs, YawConvention convention,
                      std::optional<bool> radians);

}  // namespace cvml::data

namespace cvml::data {
// The poses of one split of the seed's Oxford_split folder: "training" (training.txt +
// train_yaw.npy), "validation" (validation.txt + val_yaw.npy), "test1".."test3"
// (testK_j.txt + its slice of test_yaw.npy, which holds test1 + test2 + test3 in that order).
std::vector<Pose> readRobotCarSplitPoses(const std::filesystem::path& root, const std::string& split);
// The files readRobotCarSplitPoses(root, split) reads (for reports): the list and its yaw file; for
// a test split every testK_j.txt present (the yaw file's slice depends on them all) + test_yaw.npy.
std::vector<std::filesystem::path> robotCarSplitFiles(const std::filesystem::path& root, const std::string& split);
}  // namespace cvml::data
