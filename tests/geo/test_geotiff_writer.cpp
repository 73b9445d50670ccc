// GeoTiffWriter's own parallel DEFLATE path against GDAL's own writer.
#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "cvml/common/prng.hpp"
#include "cvml/geo/raster.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml;
using namespace cvml::geo;

namespace {
std::string bytesOf(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// Writes a w x h raster of `bands` bands (smooth gradients + noise, a mask with holes) in strips
// of `strip` rows.
void write(const fs::path& p, int w, int h, int bands, bool own, int threads, int strip, bool overviews = false,
           std::vector<std::string> co = {}) {
  GeoTiffOptions o;
  o.creation_options = std::move(co);
  o.mask = true;
  o.own_deflate = own;
  o.threads = threads;
  GeoTiffWriter wr(p, w, h, bands, GeoTransform::northUp(500000, 5700000, 0.5, 0.5), Crs::fromEpsg(32630), o, true,
                   "test");
  Pcg32 rng(7, 3);
  std::vector<std::uint8_t> px, m;
  for (int r0 = 0; r0 < h; r0 += strip) {
    const int n = std::min(strip, h - r0);
    px.resize(static_cast<std::size_t>(w) * n * bands);
    m.resize(static_cast<std::size_t>(w) * n);
    for (int y = 0; y < n; ++y)
      for (int x = 0; x < w; ++x) {
        for (int b = 0; b < bands; ++b)
          px[(static_cast<std::size_t>(y) * w + x) * bands + b] =
              static_cast<std::uint8_t>((x * (b + 1) + (r0 + y) * 3) / 7 + rng.uniformInt(9));
        m[static_cast<std::size_t>(y) * w + x] = ((x / 37 + (r0 + y) / 23) % 5 == 0) ? 0 : 255;
      }
    wr.writeRows(r0, n, px.data());
    wr.writeMaskRows(r0, n, m.data());
  }
  if (overviews) wr.buildOverviews();
  wr.close();
}
}  // namespace

TEST_CASE("own DEFLATE writer: same pixels and mask as GDAL's writer, bytes independent of threads", "[raster]") {
  for (const int bands : {1, 3, 4}) {
    INFO(bands << " bands");
    // 1300 x 1100: partial tiles on both edges; strips of 256 rows: two per block row.
    write("gdal.tif", 1300, 1100, bands, false, 1, 256);
    write("own1.tif", 1300, 1100, bands, true, 1, 256);
    write("own2.tif", 1300, 1100, bands, true, 2, 300);
    CHECK(bytesOf("own1.tif") == bytesOf("own2.tif"));
    const RasterReader a("gdal.tif", "t"), b("own1.tif", "t");
    REQUIRE(b.width() == 1300);
    REQUIRE(b.height() == 1100);
    CHECK(b.geoTransform().toGdal() == a.geoTransform().toGdal());
    CHECK(b.crs().isSame(a.crs()));
    std::vector<std::uint8_t> ra(1300 * 1100 * 3), ma(1300 * 1100), rb(ra.size()), mb(ma.size());
    a.readWindow(0, 0, 1300, 1100, ra.data(), ma.data());
    b.readWindow(0, 0, 1300, 1100, rb.data(), mb.data());
    CHECK(test::bytesDiffer(ra, rb) == "");
    CHECK(test::bytesDiffer(ma, mb) == "");
    if (bands != 4) CHECK(std::count(mb.begin(), mb.end(), 0) > 10000);  // 4 bands: the alpha band rules
    const auto info = test::runCommand("gdalinfo own1.tif");
    CHECK(info.out.find("COMPRESSION=DEFLATE") != std::string::npos);
    CHECK(info.out.find("Mask Flags: PER_DATASET") != std::string::npos);
    CHECK(info.err.empty());
    // Within a few % of GDAL's size (GDAL runs libdeflate one level higher).
    CHECK(fs::file_size("own1.tif") < 1.1 * fs::file_size("gdal.tif"));
  }
  // BigTIFF through the same raw-tile path.
  write("gdal3.tif", 1300, 1100, 3, false, 1, 256);
  write("big.tif", 1300, 1100, 3, true, 2, 256, false, {"BIGTIFF=YES"});
  {
    std::ifstream in("big.tif", std::ios::binary);
    char head[4] = {};
    in.read(head, 4);
    CHECK(head[2] == 43);  // BigTIFF's version number
    const RasterReader a("gdal3.tif", "t"), b("big.tif", "t");
    std::vector<std::uint8_t> ra(1300 * 1100 * 3), ma(1300 * 1100), rb(ra.size()), mb(ma.size());
    a.readWindow(0, 0, 1300, 1100, ra.data(), ma.data());
    b.readWindow(0, 0, 1300, 1100, rb.data(), mb.data());
    CHECK(test::bytesDiffer(ra, rb) == "");
    CHECK(test::bytesDiffer(ma, mb) == "");
  }
  // Overviews after the raw writes.
  write("ovr.tif", 1300, 1100, 3, true, 2, 512, true);
  CHECK(test::runCommand("gdalinfo ovr.tif").out.find("Overviews: 650x550") != std::string::npos);
  // Out-of-order rows are refused.
  GeoTiffOptions o;
  o.own_deflate = true;
  GeoTiffWriter wr("bad.tif", 600, 600, 3, GeoTransform::northUp(0, 0, 1, 1), Crs::fromEpsg(3857), o, true, "test");
  std::vector<std::uint8_t> px(600 * 100 * 3, 7);
  CHECK_THROWS_WITH(wr.writeRows(100, 100, px.data()), Catch::Contains("rows must be written in order"));
}
