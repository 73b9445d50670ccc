#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>

#include "cvml/common/error.hpp"
#include "cvml/data/vigor.hpp"
#include "test_support.hpp"

using namespace cvml::data;

TEST_CASE("VIGOR names parse", "[vigor]") {
  const auto p = parseVigorPanoName("s-0__SnpcZyNsnt7JA2_hw,40.749783,-73.981849,.jpg");
  REQUIRE(p);
  CHECK(p->panoid == "s-0__SnpcZyNsnt7JA2_hw");
  CHECK(p->position.lat_deg == 40.749783);
  CHECK(p->position.lon_deg == -73.981849);
  const auto s = parseVigorSatelliteName("satellite_40.7496417954_-73.981897008.png");
  REQUIRE(s);
  CHECK(s->lat_deg == 40.7496417954);
  CHECK_FALSE(parseVigorPanoName("abc.jpg"));
  CHECK_FALSE(parseVigorSatelliteName("sat_1_2.png"));
  CHECK(findVigorCity("Seattle")->metres_per_pixel == 0.100817);
  CHECK(findVigorCity("Paris") == nullptr);
  CHECK(vigorPositiveLimitPx(0.114) == 160.0);
}

TEST_CASE("offsets follow VIGOR's sign convention on the real files", "[vigor]") {
  // The first New York test line: pano ...,40.749783,-73.981849 against its positive
  // satellite_40.7496417954_-73.981897008.png, labelled r = -139, c = -34.
  const auto lines = readVigorSplitFile(cvml::test::dataDir() / "vigor/splits/NewYork/same_area_balanced_test__corrected.txt");
  REQUIRE(lines.size() == 120);
  const auto& l = lines[0];
  CHECK(l.pairs[0].r == -139.0);
  CHECK(l.pairs[0].c == -34.0);
  const auto pano = parseVigorPanoName(l.panorama);
  const auto sat = parseVigorSatelliteName(l.pairs[0].satellite);
  const VigorPair implied = offsetFromNames(pano->position, *sat, 0.113248);
  // Panorama north of the image centre -> r < 0 (row above 320); west -> c > 0? here it is east
  // of the centre (lon -73.981849 > -73.981897), so c < 0 and the column is right of 320.
  CHECK(implied.r == Approx(-139).margin(3));
  CHECK(implied.c == Approx(-34).margin(3));
  const auto px = panoPixelInSatellite(l.pairs[0]);
  CHECK(px.y == 320 - 139);
  CHECK(px.x == 320 + 34);
}

TEST_CASE("split lines are validated with file and line", "[vigor]") {
  {
    std::ofstream f("s.txt");
    f << "p,1,2,.jpg satellite_1_2.png 0 0 satellite_1_2.png 0 0 satellite_1_2.png 0 0 satellite_1_2.png 0\n";
  }
  CHECK_THROWS_WITH(readVigorSplitFile("s.txt"),
                    "vigor: s.txt:1: expected 13 fields (panorama and 4 x satellite r c), got 12");
  {
    std::ofstream f("s2.txt");
    f << "p,1,2,.jpg satellite_1_2.png 0 0 satellite_1_2.png 0 x satellite_1_2.png 0 0 satellite_1_2.png 0 0\n";
  }
  CHECK_THROWS_WITH(readVigorSplitFile("s2.txt"),
                    "vigor: s2.txt:1: field 7 (c): expected a finite number, got 'x'");
  {
    std::ofstream f("s3.txt");
    f << "../p,1,2,.jpg satellite_1_2.png 0 0 satellite_1_2.png 0 0 satellite_1_2.png 0 0 satellite_1_2.png 0 0\n";
  }
  CHECK_THROWS_WITH(readVigorSplitFile("s3.txt"),
                    "vigor: s3.txt:1: '../p,1,2,.jpg' must be a plain file name (no path)");
  // An empty file (or blank lines only) is a broken tree, named as such -- not "0 panoramas" later.
  std::ofstream("empty.txt") << "\n\n";
  CHECK_THROWS_WITH(readVigorSplitFile("empty.txt"), "vigor: empty.txt: no panorama lines (an empty split file)");
  CHECK_THROWS_WITH(readVigorSatelliteList("empty.txt"), "vigor: empty.txt: no satellite names (an empty list)");
}
