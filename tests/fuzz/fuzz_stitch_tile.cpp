// A tile as cvml-stitch meets it: a world file (strict six numbers) beside an image whose bytes
// GDAL reads (PNG, JPEG or GeoTIFF headers, then the pixels through the tile decoder). The input is
// split at the first NUL byte: world-file text, then one byte choosing the extension, then the
// image bytes. The decoded-tile limit (max_memory, here 16 MB) bounds what any header may claim.
#include <filesystem>

#include "../../libgeo/src/stitch_internal.hpp"
#include "cvml/geo/gdal_support.hpp"
#include "cvml/geo/stitch.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  cvml::geo::initGdal();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const std::string in(reinterpret_cast<const char*>(data), size);
  const std::size_t cut = in.find('\0');
  if (cut == std::string::npos || cut + 1 >= in.size()) return 0;
  static const char* const kExt[] = {".png", ".jpg", ".tif"};
  const std::string ext = kExt[static_cast<unsigned char>(in[cut + 1]) % 3];
  const auto dir = cvml::fuzz::scratch() / "tiles";
  std::filesystem::remove_all(dir);
  cvml::fuzz::put("tiles/t" + ext, in.substr(cut + 2));
  cvml::fuzz::put(std::string("tiles/t.") + ext[1] + ext[3] + "w", in.substr(0, cut));
  cvml::geo::StitchOptions o;
  o.input = dir;
  o.output = cvml::fuzz::scratch() / "m.tif";
  o.src_crs = "EPSG:3857";
  o.max_memory = std::size_t{16} << 20;
  cvml::fuzz::expectParsedOrError([&] {
    std::vector<std::string> skipped;
    const auto tiles = cvml::geo::discoverTiles(o, &skipped);
    for (const auto& t : tiles) cvml::geo::detail::decodeTile(t);
  });
  return 0;
}
