// .npy arrays (the seed's yaw files): header dictionary, dtype, shape, data length.
#include "cvml/data/npy.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const auto p = cvml::fuzz::put("yaw.npy", std::string(reinterpret_cast<const char*>(data), size));
  cvml::fuzz::expectParsedOrError([&] { cvml::data::readNpy1D(p); });
  return 0;
}
