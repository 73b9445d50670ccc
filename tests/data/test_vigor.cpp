#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <fstream>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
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
  const auto lines =
      readVigorSplitFile(cvml::test::dataDir() / "vigor/splits/NewYork/same_area_balanced_test__corrected.txt");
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
  const std::string sat = " satellite_1_2.png 0 0";
  const std::pair<std::string, std::string> cases[] = {
      {"p,1,2,.jpg" + sat + sat + sat + " satellite_1_2.png 0\n",
       "vigor: s.txt:1: expected 13 fields (panorama and 4 x satellite r c), got 12"},
      {"p,1,2,.jpg" + sat + " satellite_1_2.png 0 x" + sat + sat + "\n",
       "vigor: s.txt:1: field 7 (c): expected a finite number, got 'x'"},
      {"../p,1,2,.jpg" + sat + sat + sat + sat + "\n",
       "vigor: s.txt:1: '../p,1,2,.jpg' must be a plain file name (no path)"},
  };
  for (const auto& [content, message] : cases)
    CHECK(cvml::test::errorOf("s.txt", content, [](const auto& p) { readVigorSplitFile(p); }) == message);
  // An empty file (or blank lines only) is a broken tree, named as such -- not "0 panoramas" later.
  std::ofstream("empty.txt") << "\n\n";
  CHECK_THROWS_WITH(readVigorSplitFile("empty.txt"), "vigor: empty.txt: no panorama lines (an empty split file)");
  CHECK_THROWS_WITH(readVigorSatelliteList("empty.txt"), "vigor: empty.txt: no satellite names (an empty list)");
}

TEST_CASE("the split-line writer reproduces the real release's lines byte for byte", "[vigor]") {
  const auto path = cvml::test::dataDir() / "vigor/splits/NewYork/same_area_balanced_test__corrected.txt";
  const auto lines = readVigorSplitFile(path);
  const auto text = cvml::readLines(path, "t");
  REQUIRE(lines.size() == text.size());
  for (std::size_t i = 0; i < lines.size(); ++i)
    CHECK(formatVigorSplitLine(lines[i].panorama, lines[i].pairs) == text[i] + "\n");
  CHECK(formatVigorSatelliteList({"satellite_1_2.png", "satellite_3_4.png"}) ==
        "satellite_1_2.png\nsatellite_3_4.png\n");
}

TEST_CASE("samples table: written rows read back, quoted names keep their commas, bad rows name file:line", "[vigor]") {
  const auto lines =
      readVigorSplitFile(cvml::test::dataDir() / "vigor/splits/NewYork/same_area_balanced_test__corrected.txt");
  std::vector<VigorSample> rows;
  for (const auto& l : lines)
    for (int k = 0; k < 4; ++k)
      rows.push_back({l.panorama, l.pairs[k].satellite, k ? VigorKind::kSemiPositive : VigorKind::kPositive,
                      l.pairs[k].r + 0.1 * k, l.pairs[k].c, "NewYork", 0});
  CHECK(vigorSamplesPath("a/b/train.txt") == std::filesystem::path("a/b/train.samples.csv"));
  { std::ofstream("train.samples.csv") << formatVigorSamplesCsv(rows); }
  const auto back = readVigorSamplesCsv("train.samples.csv");
  REQUIRE(back.size() == rows.size());
  for (std::size_t i = 0; i < rows.size(); ++i) {
    CHECK(back[i].panorama == rows[i].panorama);  // "<panoid>,<lat>,<lon>,.jpg": commas survive
    CHECK(back[i].satellite == rows[i].satellite);
    CHECK(back[i].kind == rows[i].kind);
    CHECK(back[i].r == rows[i].r);
    CHECK(back[i].c == rows[i].c);
    CHECK(back[i].city == "NewYork");
    CHECK(back[i].line == i + 2);
  }
  const std::string head = "panorama,satellite,kind,r,c,city\n";
  { std::ofstream("k.csv") << head << "\"p,1,2,.jpg\",satellite_1_2.png,negative,0,0,NewYork\n"; }
  CHECK_THROWS_WITH(readVigorSamplesCsv("k.csv"),
                    "vigor: k.csv:2: kind 'negative' is neither positive nor semi_positive");
  { std::ofstream("c.csv") << head << "\"p,1,2,.jpg\",satellite_1_2.png,positive,0,0,Paris\n"; }
  CHECK_THROWS_WITH(readVigorSamplesCsv("c.csv"), "vigor: c.csv:2: unknown VIGOR city 'Paris'");
  { std::ofstream("n.csv") << head << "\"../p,1,2,.jpg\",satellite_1_2.png,positive,0,0,NewYork\n"; }
  CHECK_THROWS_WITH(readVigorSamplesCsv("n.csv"),
                    "vigor: n.csv:2: '../p,1,2,.jpg' must be a plain file name (no path)");
  { std::ofstream("m.csv") << "panorama,city\n\"p,1,2,.jpg\",NewYork\n"; }
  CHECK_THROWS_WITH(readVigorSamplesCsv("m.csv"),
                    Catch::StartsWith("vigor: m.csv:1: the header needs column(s) satellite, kind, r, c"));
}
