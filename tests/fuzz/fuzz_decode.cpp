// Image decoding into a caller's buffer (the loader's ground images and satellite patches):
// JPEG through TurboJPEG, PNG and the rest through OpenCV, header size limits.
#include <vector>

#include "cvml/data/image_io.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const auto p = cvml::fuzz::put("image", std::string(reinterpret_cast<const char*>(data), size));
  std::vector<std::uint8_t> rgb(64 * 32 * 3);
  cvml::fuzz::expectParsedOrError([&] { cvml::data::decodeInto(p, rgb.data(), 64, 32, "fuzz"); });
  return 0;
}
