#include "cvml/data/image_io.hpp"

#include <turbojpeg.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml::data {

namespace {

struct TjHandle {
  tjhandle h = tjInitDecompress();
  ~TjHandle() {
    if (h) tjDestroy(h);
  }
};

bool isJpeg(const std::string& bytes) {
  return bytes.size() >= 3 && static_cast<unsigned char>(bytes[0]) == 0xFF &&
         static_cast<unsigned char>(bytes[1]) == 0xD8 && static_cast<unsigned char>(bytes[2]) == 0xFF;
}

bool isPng(const std::string& bytes) {
  return bytes.size() >= 24 && bytes.compare(0, 8, "\x89PNG\r\n\x1a\n") == 0;
}

std::uint32_t be32(const std::string& b, std::size_t at) {
  return (std::uint32_t(static_cast<unsigned char>(b[at])) << 24) |
         (std::uint32_t(static_cast<unsigned char>(b[at + 1])) << 16) |
         (std::uint32_t(static_cast<unsigned char>(b[at + 2])) << 8) |
         std::uint32_t(static_cast<unsigned char>(b[at + 3]));
}

[[noreturn]] void fail(const std::string& component, const std::filesystem::path& path, const std::string& why) {
  throw Error(component, path.string() + ": cannot decode (" + why + ")");
}

// Refuses a header that claims more than kMaxDecodePixels.
void checkSize(const std::filesystem::path& path, double w, double h, const std::string& component) {
  if (w * h > kMaxDecodePixels)
    throw Error(component, path.string() + ": the header claims " + formatDouble(w) + " x " + formatDouble(h) +
                               " px, more than the " + formatDouble(kMaxDecodePixels) +
                               " px an image may have here (a corrupt header or a decompression bomb)");
}

void decodeJpeg(const std::string& bytes, const std::filesystem::path& path, std::uint8_t* rgb, int width, int height,
                const std::string& component) {
  thread_local TjHandle tj;
  if (!tj.h) fail(component, path, "TurboJPEG could not start");
  const auto* buf = reinterpret_cast<const unsigned char*>(bytes.data());
  const auto size = static_cast<unsigned long>(bytes.size());
  int w = 0, h = 0, subsamp = 0, colorspace = 0;
  if (tjDecompressHeader3(tj.h, buf, size, &w, &h, &subsamp, &colorspace) != 0)
    fail(component, path, std::string("JPEG header: ") + tjGetErrorStr2(tj.h));
  checkSize(path, w, h, component);
  // The smallest DCT scaling whose output still covers the requested size (area resize after it).
  int n = 0;
  const tjscalingfactor* factors = tjGetScalingFactors(&n);
  int sw = w, sh = h;
  for (int i = 0; i < n; ++i) {
    const int fw = TJSCALED(w, factors[i]), fh = TJSCALED(h, factors[i]);
    if (fw >= width && fh >= height && static_cast<long>(fw) * fh < static_cast<long>(sw) * sh) {
      sw = fw;
      sh = fh;
    }
  }
  const bool direct = sw == width && sh == height;
  thread_local std::vector<std::uint8_t> scratch;
  std::uint8_t* dst = rgb;
  if (!direct) {
    scratch.resize(static_cast<std::size_t>(sw) * sh * 3);
    dst = scratch.data();
  }
  if (tjDecompress2(tj.h, buf, size, dst, sw, sw * 3, sh, TJPF_RGB, TJFLAG_STOPONWARNING) != 0)
    fail(component, path,
         std::string(tjGetErrorCode(tj.h) == TJERR_WARNING ? "corrupt JPEG data: " : "JPEG: ") + tjGetErrorStr2(tj.h));
  if (!direct) {
    cv::Mat out(height, width, CV_8UC3, rgb);
    cv::resize(cv::Mat(sh, sw, CV_8UC3, dst), out, out.size(), 0, 0, cv::INTER_AREA);
  }
}

}  // namespace

void decodeInto(const std::filesystem::path& path, std::uint8_t* rgb, int width, int height,
                const std::string& component) {
  if (width < 1 || height < 1) throw Error(component, path.string() + ": requested image size must be positive");
  const std::string bytes = readFile(path, component);
  if (bytes.empty()) fail(component, path, "empty file");
  if (isJpeg(bytes)) return decodeJpeg(bytes, path, rgb, width, height, component);
  if (isPng(bytes) && bytes.compare(12, 4, "IHDR") == 0) checkSize(path, be32(bytes, 16), be32(bytes, 20), component);
  const cv::Mat raw(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<char*>(bytes.data()));
  const cv::Mat bgr = cv::imdecode(raw, cv::IMREAD_COLOR);
  if (bgr.empty()) fail(component, path, "not a readable image");
  cv::Mat out(height, width, CV_8UC3, rgb);
  if (bgr.cols == width && bgr.rows == height) {
    cv::cvtColor(bgr, out, cv::COLOR_BGR2RGB);
  } else {
    cv::Mat small;
    cv::resize(bgr, small, out.size(), 0, 0, cv::INTER_AREA);
    cv::cvtColor(small, out, cv::COLOR_BGR2RGB);
  }
  if (out.data != rgb) throw Error(component, path.string() + ": internal error: decoded image was reallocated");
}

}  // namespace cvml::data
