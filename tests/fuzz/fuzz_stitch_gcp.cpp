// cvml-stitch --gcp CSV (a header naming col,row,x,y and optionally tile,name; comments allowed):
// the control points that georeference a mosaic of one 8 x 8 tile "a.png" placed by --index.
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <vector>

#include "cvml/common/log.hpp"
#include "cvml/geo/gdal_support.hpp"
#include "cvml/geo/stitch.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  cvml::geo::initGdal();
  cvml::setLogLevel(cvml::LogLevel::kError);  // outlier warnings would flood the fuzzer's output
  std::vector<unsigned char> buf;
  cv::imencode(".png", cv::Mat(8, 8, CV_8UC3, cv::Scalar(10, 20, 30)), buf);
  cvml::fuzz::put("gcp_tiles/a.png", std::string(buf.begin(), buf.end()));
  cvml::fuzz::put("gcp_index.csv", "file,crs,x0,y0,resolution\na.png,local,0,0,1\n");
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const auto gcp = cvml::fuzz::put("points.csv", std::string(reinterpret_cast<const char*>(data), size));
  cvml::geo::StitchOptions o;
  o.input = cvml::fuzz::scratch() / "gcp_tiles";
  o.output = cvml::fuzz::scratch() / "g.tif";
  o.overwrite = true;
  o.index = cvml::fuzz::scratch() / "gcp_index.csv";
  o.gcp = gcp;
  o.gcp_crs = "EPSG:32630";
  o.blend = cvml::geo::BlendMode::kLast;
  cvml::fuzz::expectParsedOrError([&] { cvml::geo::stitch(o); });
  return 0;
}
