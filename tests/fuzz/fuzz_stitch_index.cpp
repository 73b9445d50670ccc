// cvml-stitch --index CSV (file + crs,gt0..gt5 | crs,cx,cy,resolution | crs,x0,y0,resolution |
// lat,lon,zoom[,scale]) for one 8 x 8 tile "a.png".
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <vector>

#include "cvml/geo/gdal_support.hpp"
#include "cvml/geo/stitch.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  cvml::geo::initGdal();
  std::vector<unsigned char> buf;
  cv::imencode(".png", cv::Mat(8, 8, CV_8UC3, cv::Scalar(10, 20, 30)), buf);
  cvml::fuzz::put("indexed/a.png", std::string(buf.begin(), buf.end()));
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const auto index = cvml::fuzz::put("index.csv", std::string(reinterpret_cast<const char*>(data), size));
  cvml::geo::StitchOptions o;
  o.input = cvml::fuzz::scratch() / "indexed";
  o.output = cvml::fuzz::scratch() / "m.tif";
  o.index = index;
  cvml::fuzz::expectParsedOrError([&] {
    std::vector<std::string> skipped;
    cvml::geo::discoverTiles(o, &skipped);
  });
  return 0;
}
