// RobotCar lists, lookups and list + yaw pairs (the seed's Oxford_split format), and traversal
// CSVs (cvml-synth / cvml-split). The input is split at the first NUL byte: list text, then the yaw
// .npy bytes; the text is also read as a traversal CSV.
#include "cvml/data/poses.hpp"
#include "cvml/data/robotcar.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const std::string in(reinterpret_cast<const char*>(data), size);
  const std::size_t cut = in.find('\0');
  const auto list = cvml::fuzz::put("list.txt", in.substr(0, cut));
  const auto yaw = cvml::fuzz::put("yaw.npy", cut == std::string::npos ? std::string() : in.substr(cut + 1));
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readRobotCarList(list); });
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readRobotCarLookup(list); });
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readRobotCarPoses(list, yaw); });
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readTraversalCsv(list); });
  return 0;
}
