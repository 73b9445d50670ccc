#include <catch2/catch.hpp>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "test_support.hpp"

using namespace cvml::data;

namespace {
void writeRaw(const std::string& path, const std::string& bytes) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  std::fwrite(bytes.data(), 1, bytes.size(), f);
  std::fclose(f);
}

std::string npyBytes(const std::string& dict, const std::string& payload, int version = 1) {
  std::string header = dict;
  const std::size_t pre = version == 1 ? 10 : 12;
  header.append((64 - (pre + header.size() + 1) % 64) % 64, ' ');
  header += '\n';
  std::string out = "\x93NUMPY";
  out.push_back(static_cast<char>(version));
  out.push_back('\0');
  if (version == 1) {
    out.push_back(static_cast<char>(header.size() & 0xff));
    out.push_back(static_cast<char>(header.size() >> 8));
  } else {
    for (int i = 0; i < 4; ++i) out.push_back(static_cast<char>((header.size() >> (8 * i)) & 0xff));
  }
  return out + header + payload;
}
}  // namespace

TEST_CASE("reads the real RobotCar yaw file", "[npy]") {
  const auto yaw = readNpy1D(cvml::test::dataDir() / "oxford_split/test1_yaw_head300.npy");
  REQUIRE(yaw.size() == 300);
  for (double y : yaw) CHECK(std::abs(y) <= M_PI + 1e-12);
  if (cvml::test::haveSharedData()) {
    CHECK(readNpy1D(cvml::test::sharedDataDir() / "oxford_split/train_yaw.npy").size() == 17067);
    CHECK(readNpy1D(cvml::test::sharedDataDir() / "oxford_split/val_yaw.npy").size() == 1698);
    const auto test = readNpy1D(cvml::test::sharedDataDir() / "oxford_split/test_yaw.npy");
    REQUIRE(test.size() == 5089);
    for (int i = 0; i < 300; ++i) CHECK(test[i] == yaw[i]);
  }
}

TEST_CASE("write/read round trip is exact and NumPy-compatible", "[npy]") {
  const std::vector<double> v = {0.0, -3.141592653589793, 1e-300, 2.5, 123456.789};
  writeNpy1D("y.npy", v, false);
  CHECK(readNpy1D("y.npy") == v);
  const std::string bytes = cvml::readFile("y.npy", "t");
  CHECK((bytes.size() - 5 * 8) % 64 == 0);  // header padded to 64 bytes like numpy.save
  CHECK_THROWS(writeNpy1D("y.npy", v, false));
  // Cross-check with NumPy itself when Debian's python3-numpy is there.
  if (std::filesystem::exists("/usr/bin/python3")) {
    const auto r = cvml::test::runCommand(
        "/usr/bin/python3 -c \"import numpy as n; a=n.load('y.npy'); print(a.dtype, a.shape, repr(a[1]))\"");
    if (r.exit_code == 0) CHECK(r.out == "float64 (5,) -3.141592653589793\n");
  }
}

TEST_CASE("float32, version 2 and fortran_order for 1-D are accepted", "[npy]") {
  float f[3] = {1.5f, -2.25f, 3.0f};
  writeRaw("f.npy", npyBytes("{'descr': '<f4', 'fortran_order': True, 'shape': (3,), }",
                             std::string(reinterpret_cast<char*>(f), 12), 2));
  CHECK(readNpy1D("f.npy") == std::vector<double>{1.5, -2.25, 3.0});
}

TEST_CASE("anything else is a clear error naming the file", "[npy]") {
  const std::string eight(8, '\0');
  writeRaw("be.npy", npyBytes("{'descr': '>f8', 'fortran_order': False, 'shape': (1,), }", eight));
  CHECK_THROWS_WITH(readNpy1D("be.npy"),
                    "npy: be.npy: dtype '>f8' is not supported (need little-endian float64 '<f8' or "
                    "float32 '<f4')");
  writeRaw("i8.npy", npyBytes("{'descr': '<i8', 'fortran_order': False, 'shape': (1,), }", eight));
  CHECK_THROWS_WITH(readNpy1D("i8.npy"), Catch::StartsWith("npy: i8.npy: dtype '<i8'"));
  writeRaw("2d.npy", npyBytes("{'descr': '<f8', 'fortran_order': False, 'shape': (1, 1), }", eight));
  CHECK_THROWS_WITH(readNpy1D("2d.npy"), "npy: 2d.npy: shape (1, 1) is not 1-D");
  writeRaw("short.npy", npyBytes("{'descr': '<f8', 'fortran_order': False, 'shape': (2,), }", eight));
  CHECK_THROWS_WITH(readNpy1D("short.npy"), "npy: short.npy: payload is 8 bytes, expected 16 for 2 values");
  writeRaw("junk.npy", "hello world, not numpy");
  CHECK_THROWS_WITH(readNpy1D("junk.npy"), "npy: junk.npy: not a NumPy .npy file (bad magic)");
  CHECK_THROWS_WITH(readNpy1D("missing.npy"), Catch::StartsWith("npy: missing.npy: cannot open"));
}
