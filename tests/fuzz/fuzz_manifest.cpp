// cvml-split's manifest.json as `cvml-split verify` reads it: JSON syntax, then the schema (types,
// settings, the listed files and hashes). The dataset root it names does not exist here, so a
// well-formed manifest ends in "root not found"-style errors: what is fuzzed is everything before.
#include "cvml/splits/vigor_split.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const auto p = cvml::fuzz::put("split/manifest.json", std::string(reinterpret_cast<const char*>(data), size));
  cvml::fuzz::expectParsedOrError([&] { cvml::splits::verifySplit(p, cvml::fuzz::scratch() / "no-such-root"); });
  return 0;
}
