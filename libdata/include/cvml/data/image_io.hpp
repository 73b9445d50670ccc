#pragma once
// Image decoding straight into a caller's buffer (the loader's shared-memory slots).
//
// Output: 8-bit RGB, interleaved, row-major, top row first, `width * height * 3` bytes with no
// padding. When the file's size differs from the requested one the image is resized with area
// averaging (cv::INTER_AREA: the right filter when shrinking). JPEG files are decoded by
// libjpeg-turbo (TurboJPEG) directly into the buffer in RGB order, and when the requested size is
// at most 1/2, 1/4 or 1/8 of the file's, with the DCT's own downscaling first (the decode then
// touches 4-64x fewer pixels); any warning of libjpeg (a truncated or corrupt stream) is an error,
// not a silently grey image. Other formats (PNG, TIFF, BMP, ...) go through OpenCV.
// Size limit: a JPEG or PNG whose header claims more than kMaxDecodePixels pixels (a corrupt
// header, or a decompression bomb: a small file that would decode to gigabytes) is refused from
// its header, before anything is allocated; other formats are bounded by OpenCV's own limit
// (CV_IO_MAX_IMAGE_PIXELS, 2^30 by default).

#include <cstdint>
#include <filesystem>
#include <string>

namespace cvml::data {

// 2^27 px (128 Mpx, 384 MB of RGB): 64 times a VIGOR panorama (2048 x 1024).
inline constexpr double kMaxDecodePixels = 134217728.0;

// Decodes `path` into rgb (width * height * 3 bytes), resizing when needed. Errors name the file:
// "<component>: <path>: cannot decode (corrupt JPEG data: ...)". Thread-safe.
void decodeInto(const std::filesystem::path& path, std::uint8_t* rgb, int width, int height,
                const std::string& component);

}  // namespace cvml::data
