// GPX tracks (cvml-sample --poses x.gpx): expat, segments, attributes, ranges.
#include "cvml/data/poses.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const auto p = cvml::fuzz::put("track.gpx", std::string(reinterpret_cast<const char*>(data), size));
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readGpxPoses(p); });
  return 0;
}
