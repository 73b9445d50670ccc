// Pose CSV (cvml-sample --poses x.csv): header-keyed columns, strict numbers and ranges.
#include "cvml/data/poses.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const auto p = cvml::fuzz::put("poses.csv", std::string(reinterpret_cast<const char*>(data), size));
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readCsvPoses(p, cvml::data::YawConvention::kCompass, false); });
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readCsvPoses(p, cvml::data::YawConvention::kRobotCar, true); });
  return 0;
}
