#include "cvml/data/npy.hpp"

#include <cstdint>
#include <cstring>
#include <string>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml::data {

namespace {
constexpr char kMagic[] = "\x93NUMPY";

std::uint32_t readLe(const unsigned char* p, int bytes) {
  std::uint32_t v = 0;
  for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

// The text after "'key':" in a NumPy header dict, trimmed ("" when the key is absent).
std::string_view valueOf(std::string_view header, std::string_view key) {
  const std::string quoted = "'" + std::string(key) + "'";
  const std::size_t at = header.find(quoted);
  if (at == std::string_view::npos) return {};
  std::size_t i = at + quoted.size();
  while (i < header.size() && header[i] == ' ') ++i;
  if (i >= header.size() || header[i] != ':') return {};
  return trim(header.substr(i + 1));
}

[[noreturn]] void fail(const std::filesystem::path& path, const std::string& what) {
  throw Error("npy", path.string() + ": " + what);
}
}  // namespace

std::vector<double> readNpy1D(const std::filesystem::path& path) {
  const std::string bytes = readFile(path, "npy");
  const auto* u = reinterpret_cast<const unsigned char*>(bytes.data());
  if (bytes.size() < 10 || std::memcmp(bytes.data(), kMagic, 6) != 0) fail(path, "not a NumPy .npy file (bad magic)");
  const int major = u[6];
  std::size_t header_len = 0, header_start = 0;
  if (major == 1) {
    header_len = readLe(u + 8, 2);
    header_start = 10;
  } else if (major == 2 || major == 3) {
    if (bytes.size() < 12) fail(path, "truncated header");
    header_len = readLe(u + 8, 4);
    header_start = 12;
  } else {
    fail(path, "unsupported .npy format version " + std::to_string(major));
  }
  if (header_start + header_len > bytes.size()) fail(path, "truncated header");
  const std::string header = bytes.substr(header_start, header_len);

  const std::string_view descr_v = valueOf(header, "descr");
  if (descr_v.size() < 2 || descr_v[0] != '\'') fail(path, "header has no 'descr'");
  const std::string descr(descr_v.substr(1, descr_v.find('\'', 1) - 1));
  const std::string_view order_v = valueOf(header, "fortran_order");
  if (!startsWith(order_v, "True") && !startsWith(order_v, "False")) fail(path, "header has no 'fortran_order'");
  const std::string_view shape_v = valueOf(header, "shape");
  if (shape_v.empty() || shape_v[0] != '(' || shape_v.find(')') == std::string_view::npos)
    fail(path, "header has no 'shape'");
  const std::string shape_text(shape_v.substr(1, shape_v.find(')') - 1));

  std::size_t item = 0;
  if (descr == "<f8")
    item = 8;
  else if (descr == "<f4")
    item = 4;
  else
    fail(path, "dtype '" + descr +
                   "' is not supported (need little-endian float64 '<f8' or "
                   "float32 '<f4')");

  std::vector<std::string_view> dims;
  for (auto d : split(shape_text, ','))
    if (!trim(d).empty()) dims.push_back(trim(d));
  if (dims.size() != 1) fail(path, "shape (" + shape_text + ") is not 1-D");
  std::int64_t n = 0;
  if (!tryParseInt(dims[0], n) || n < 0) fail(path, "bad shape (" + shape_text + ")");

  const std::size_t payload = header_start + header_len;
  const std::size_t expected = static_cast<std::size_t>(n) * item;
  if (bytes.size() - payload != expected)
    fail(path, "payload is " + std::to_string(bytes.size() - payload) + " bytes, expected " + std::to_string(expected) +
                   " for " + std::to_string(n) + " values");
  std::vector<double> out(static_cast<std::size_t>(n));
  const char* p = bytes.data() + payload;
  // The project only targets little-endian hosts (x86-64, aarch64), checked at compile time.
  static_assert(sizeof(double) == 8 && sizeof(float) == 4);
  for (std::size_t i = 0; i < out.size(); ++i) {
    if (item == 8) {
      std::memcpy(&out[i], p + 8 * i, 8);
    } else {
      float f;
      std::memcpy(&f, p + 4 * i, 4);
      out[i] = f;
    }
  }
  return out;
}

std::vector<char> encodeNpy1D(const std::vector<double>& values) {
  std::string header = "{'descr': '<f8', 'fortran_order': False, 'shape': (" + std::to_string(values.size()) + ",), }";
  // magic(6) + version(2) + len(2) + header + '\n' padded to a multiple of 64.
  const std::size_t unpadded = 10 + header.size() + 1;
  header.append((64 - unpadded % 64) % 64, ' ');
  header.push_back('\n');
  std::string out(kMagic, 6);
  out.push_back('\x01');
  out.push_back('\x00');
  out.push_back(static_cast<char>(header.size() & 0xff));
  out.push_back(static_cast<char>(header.size() >> 8));
  out += header;
  out.append(reinterpret_cast<const char*>(values.data()), 8 * values.size());
  return std::vector<char>(out.begin(), out.end());
}

void writeNpy1D(const std::filesystem::path& path, const std::vector<double>& values, bool overwrite) {
  const std::vector<char> bytes = encodeNpy1D(values);
  writeFileAtomic(path, std::string_view(bytes.data(), bytes.size()), overwrite, "npy");
}

}  // namespace cvml::data
