#pragma once
// Oxford RobotCar lists in the format of the seed's Oxford_split/ release.
//
// List line (training.txt, validation.txt, test{1,2,3}_j.txt):
//   <date>/ground/<E>_<N>.png <date>/satellite/<E>_<N>.png <E> <N>
// with E, N the UTM zone 30U (EPSG:32630) easting and northing of the camera in metres.
// Yaw (train_yaw.npy, val_yaw.npy, test_yaw.npy): float64 radians within +-pi, one per line, in
// the list's order; 0 = heading WEST, angles grow CLOCKWISE seen from above, relative to TRUE
// north (the "robotcar" convention; enu_yaw_rad = pi - robotcar_yaw_rad).
// Lookup line (lookup_*.txt): <date>/stereo/centre/<timestamp_us>.png <date>/ground/<E>_<N>.png

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace cvml::data {

// The UTM zone of every RobotCar pose.
inline constexpr const char* kRobotCarUtmZone = "30U";
inline constexpr int kRobotCarEpsg = 32630;

struct RobotCarEntry {
  std::string ground;      // relative path of the ground image
  std::string satellite;   // relative path of the seed's per-pose satellite crop
  std::string traversal;   // <date>, the first path component
  double easting_m = 0.0;  // UTM 30U
  double northing_m = 0.0;
  std::size_t line = 0;  // 1-based line number in the list file
};

// Reads a list file; every line is validated (4 fields, safe relative paths under one <date>,
// finite coordinates). Errors name the file and line.
std::vector<RobotCarEntry> readRobotCarList(const std::filesystem::path& path);

struct RobotCarLookup {
  std::string raw_image;  // <date>/stereo/centre/<timestamp>.png
  std::string ground;     // <date>/ground/<E>_<N>.png
  std::int64_t timestamp_us = 0;
};
std::vector<RobotCarLookup> readRobotCarLookup(const std::filesystem::path& path);

// Writers, beside their readers: every list or lookup line the project writes (cvml-synth's
// RobotCar tree, cvml-split's RobotCar lists) is made here, and reads back through the readers
// above to the same entry.
//
// A pose's image file stem "<E>_<N>": each coordinate in the shortest decimal that reads back to
// the same double (formatDouble), the naming of the seed's release (e.g. "619947.05_5736243.6").
std::string robotCarImageStem(double easting_m, double northing_m);
// The entry of a pose of traversal `date`: <date>/ground/<stem>.png, <date>/satellite/<stem>.png.
RobotCarEntry robotCarEntry(const std::string& date, double easting_m, double northing_m);
// The lookup of a pose: <date>/stereo/centre/<timestamp_us>.png and the entry's ground image.
RobotCarLookup robotCarLookup(const RobotCarEntry& entry, std::int64_t timestamp_us);
// "<ground> <satellite> <E> <N>\n" and "<raw_image> <ground>\n".
std::string formatRobotCarListLine(const RobotCarEntry& e);
std::string formatRobotCarLookupLine(const RobotCarLookup& l);

// Traversal CSV: the whole pose stream of one traversal before thinning (cvml-synth writes
// robotcar/traversals/<date>.csv; cvml-split thins it into lists). Header
//   timestamp_us,easting,northing,yaw_rad[,kept]
// easting/northing in UTM 30U metres; yaw_rad in the robotcar convention (radians, 0 = west,
// clockwise) within [-pi, pi]; kept (optional, 0/1): the pose is in cvml-synth's own lists. Columns
// are found by header name, in any order; extra columns are ignored.
struct TraversalPose {
  std::int64_t timestamp_us = 0;
  double easting_m = 0.0, northing_m = 0.0;
  double yaw_rad = 0.0;
  bool kept = false;
  std::size_t line = 0;  // 1-based line in the file (0 for poses not read from a file)
};
// Rows sorted by timestamp (stable); a repeated timestamp, a yaw outside [-pi, pi] or a
// non-numeric field is refused naming file:line (cvml::Error "robotcar").
std::vector<TraversalPose> readTraversalCsv(const std::filesystem::path& path);
// The file's text, header included, with the kept column; reads back through readTraversalCsv to
// the same values (numbers in shortest round-trip form).
std::string formatTraversalCsv(const std::vector<TraversalPose>& poses);

// Heading conversions for the robotcar yaw convention (radians, no wrapping).
// enu: 0 = east, counter-clockwise.   compass: 0 = north, clockwise.
inline double enuYawFromRobotCarYaw(double robotcar_yaw_rad) {
  return 3.14159265358979323846 - robotcar_yaw_rad;
}
inline double compassFromRobotCarYaw(double robotcar_yaw_rad) {
  return robotcar_yaw_rad - 0.5 * 3.14159265358979323846;  // west (compass 270 deg) at 0
}

}  // namespace cvml::data
