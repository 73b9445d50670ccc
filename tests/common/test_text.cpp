#include <catch2/catch.hpp>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/hash.hpp"
#include "cvml/common/text.hpp"

TEST_CASE("strict number parsing", "[text]") {
  CHECK(cvml::parseDouble("619787.1450088092", "t", "e") == 619787.1450088092);
  CHECK(cvml::parseDouble("-139.0", "t", "e") == -139.0);
  CHECK_THROWS_WITH(cvml::parseDouble("12x", "vigor", "f.txt:3: offset"),
                    "vigor: f.txt:3: offset: expected a finite number, got '12x'");
  CHECK_THROWS(cvml::parseDouble("nan", "t", "x"));
  CHECK_THROWS(cvml::parseDouble("", "t", "x"));
  CHECK(cvml::parseInt("1439562296582428", "t", "x") == 1439562296582428LL);
  CHECK_THROWS(cvml::parseInt("1.5", "t", "x"));
}

TEST_CASE("formatDouble round-trips", "[text]") {
  for (double v : {0.1, 619787.1450088092, -73.981849, 1e-300, 0.09240351462361521}) {
    CHECK(cvml::parseDouble(cvml::formatDouble(v), "t", "x") == v);
  }
  CHECK(cvml::formatDouble(0.5) == "0.5");
  CHECK(cvml::formatDouble(600000) == "600000");
  CHECK(cvml::formatDouble(-0.00025) == "-0.00025");
  CHECK(cvml::formatDouble(1e-7) == "1e-07");
  CHECK(cvml::formatDouble(1e300) == "1e+300");
}

TEST_CASE("splitting", "[text]") {
  auto f = cvml::splitWhitespace("  a  b\tc \r");
  REQUIRE(f.size() == 3);
  CHECK(f[2] == "c");
  CHECK(cvml::split("a,,b", ',').size() == 3);
}

TEST_CASE("safe relative paths", "[text]") {
  CHECK(cvml::isSafeRelativePath("2015-08-14-14-54-57/ground/1_2.png"));
  CHECK_FALSE(cvml::isSafeRelativePath("../etc/passwd"));
  CHECK_FALSE(cvml::isSafeRelativePath("a/../b"));
  CHECK_FALSE(cvml::isSafeRelativePath("/abs"));
  CHECK_FALSE(cvml::isSafeRelativePath("a//b"));
}

TEST_CASE("sha256 matches the FIPS 180-2 examples", "[hash]") {
  CHECK(cvml::sha256Hex("abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  CHECK(cvml::sha256Hex("") == "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
}

TEST_CASE("readLines drops CR and the final newline", "[text]") {
  {
    std::FILE* f = std::fopen("l.txt", "wb");
    std::fputs("a\r\nb\n", f);
    std::fclose(f);
  }
  const auto lines = cvml::readLines("l.txt", "t");
  REQUIRE(lines.size() == 2);
  CHECK(lines[0] == "a");
  CHECK_THROWS_WITH(cvml::readLines("missing.txt", "t"), "t: missing.txt: cannot open: No such file or directory");
}

TEST_CASE("CSV fields with commas are quoted and read back", "[text]") {
  const std::string pano = "XG6c328wOughEQGYixsp9H,40.749866,-73.981900,.jpg";
  CHECK(cvml::csvField(pano) == "\"" + pano + "\"");
  CHECK(cvml::csvField("plain") == "plain");
  CHECK(cvml::csvField("a\"b") == "\"a\"\"b\"");
  const auto f = cvml::parseCsvRecord(cvml::csvField(pano) + ",x.png," + cvml::csvField("a\"b"), "test", "csv");
  REQUIRE(f.size() == 3);
  CHECK(f[0] == pano);
  CHECK(f[1] == "x.png");
  CHECK(f[2] == "a\"b");
}
