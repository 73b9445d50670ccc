// VIGOR split lines, satellite lists (names with lat/lon, 13 fields, offsets) and cvml-split's
// samples tables (RFC 4180 quoting).
#include "cvml/data/vigor.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const auto p = cvml::fuzz::put("split.txt", std::string(reinterpret_cast<const char*>(data), size));
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readVigorSplitFile(p); });
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readVigorSatelliteList(p); });
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readVigorSamplesCsv(p); });
  return 0;
}
