#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <fstream>
#include <map>
#include <vector>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "cvml/data/poses.hpp"
#include "cvml/data/robotcar.hpp"
#include "cvml/geo/web_mercator.hpp"
#include "test_support.hpp"

using namespace cvml::data;

TEST_CASE("reads the real RobotCar list, lookup and yaw excerpt", "[robotcar]") {
  const auto dir = cvml::test::dataDir() / "oxford_split";
  const auto list = readRobotCarList(dir / "test1_j_head300.txt");
  REQUIRE(list.size() == 300);
  CHECK(list[0].traversal == "2015-08-14-14-54-57");
  CHECK(list[0].easting_m == 619787.1450088092);
  CHECK(list[0].northing_m == 5734845.910437141);
  CHECK(list[0].line == 1);
  const auto lookup = readRobotCarLookup(dir / "lookup_test1_head300.txt");
  REQUIRE(lookup.size() == 300);
  CHECK(lookup[0].timestamp_us == 1439562296582428LL);
}

TEST_CASE("real full lists have the published counts", "[robotcar]") {
  cvml::test::requireSharedData();
  const auto dir = cvml::test::sharedDataDir() / "oxford_split";
  CHECK(readRobotCarList(dir / "training.txt").size() == 17067);
  CHECK(readRobotCarList(dir / "validation.txt").size() == 1698);
  CHECK(readRobotCarList(dir / "test1_j.txt").size() == 1673);
  CHECK(readRobotCarList(dir / "test2_j.txt").size() == 1708);
  CHECK(readRobotCarList(dir / "test3_j.txt").size() == 1708);
}

TEST_CASE("the robotcar yaw convention matches the direction of travel", "[robotcar]") {
  // Sorted by the lookup timestamps, consecutive poses' direction of travel (grid bearing) must
  // agree with compassFromRobotCarYaw(yaw) (true bearing) minus the grid convergence, ~1.37 deg.
  const auto dir = cvml::test::dataDir() / "oxford_split";
  const auto list = readRobotCarList(dir / "test1_j_head300.txt");
  const auto yaw = readNpy1D(dir / "test1_yaw_head300.npy");
  const auto lookup = readRobotCarLookup(dir / "lookup_test1_head300.txt");
  std::map<std::string, std::int64_t> time_of;
  for (const auto& l : lookup) time_of[l.ground] = l.timestamp_us;
  std::vector<std::size_t> order(list.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(),
            [&](auto a, auto b) { return time_of.at(list[a].ground) < time_of.at(list[b].ground); });
  std::vector<double> err_deg;
  for (std::size_t k = 0; k + 1 < order.size(); ++k) {
    const auto& a = list[order[k]];
    const auto& b = list[order[k + 1]];
    const double de = b.easting_m - a.easting_m, dn = b.northing_m - a.northing_m;
    if (std::hypot(de, dn) < 1.0 || std::hypot(de, dn) > 20.0) continue;  // stops and gaps
    const double grid_bearing = std::atan2(de, dn);
    const double true_bearing = compassFromRobotCarYaw(yaw[order[k]]);
    const double diff = std::remainder(true_bearing - grid_bearing, 2 * M_PI) * 180 / M_PI;
    err_deg.push_back(diff);
  }
  REQUIRE(err_deg.size() > 100);
  std::sort(err_deg.begin(), err_deg.end());
  const double median = err_deg[err_deg.size() / 2];
  // True bearing - grid bearing = convergence (+1.37 deg at Oxford), within a couple of degrees.
  CHECK(std::abs(median - 1.37) < 2.0);
}

TEST_CASE("bad list lines are errors with file and line", "[robotcar]") {
  const std::pair<std::string, std::string> cases[] = {
      {"a/ground/1_2.png a/satellite/1_2.png 1 2\n../x/ground/1_2.png a/satellite/1_2.png 1 2\n",
       "robotcar: bad.txt:2: path '../x/ground/1_2.png' must be relative and must not contain '..'"},
      {"a/ground/1_2.png a/satellite/1_2.png 1\n",
       "robotcar: bad.txt:1: expected 4 fields (ground satellite easting northing), got 3"},
      {"a/ground/1_2.png a/satellite/1_2.png 1 nan\n",
       "robotcar: bad.txt:1: northing: expected a finite number, got 'nan'"},
  };
  for (const auto& [content, message] : cases)
    CHECK(cvml::test::errorOf("bad.txt", content, [](const auto& p) { readRobotCarList(p); }) == message);
}

TEST_CASE("CSV poses: numbers are whole tokens within the quantity's range", "[robotcar]") {
  using cvml::data::readCsvPoses;
  using cvml::data::YawConvention;
  std::ofstream("ok.csv") << "x,y,heading\n620000.5,5735000.25,-90\n";
  const auto p = readCsvPoses("ok.csv", YawConvention::kCompass, false);
  REQUIRE(p.size() == 1);
  CHECK(p[0].heading_deg == Approx(270.0));
  std::ofstream("big.csv") << "x,y,heading\n620000,5735000,10\n620000,5735000,1e308\n";
  CHECK_THROWS_WITH(readCsvPoses("big.csv", YawConvention::kCompass, false),
                    "poses: big.csv:3: heading 1e308 is outside -360 .. 360 deg");
  std::ofstream("rad.csv") << "x,y,heading\n620000,5735000,7\n";
  CHECK_THROWS_WITH(readCsvPoses("rad.csv", YawConvention::kRobotCar, true),
                    "poses: rad.csv:2: heading 7 is outside -2 pi .. 2 pi rad");
  // RFC 4180 quoting: a ground name with a comma (VIGOR's names hold them) is one field.
  std::ofstream("quoted.csv") << "ground,x,y,heading\n\"pano,40.73,-73.99,.jpg\",620000,5735000,10\n";
  const auto q = readCsvPoses("quoted.csv", YawConvention::kCompass, false);
  REQUIRE(q.size() == 1);
  CHECK(q[0].ground == "pano,40.73,-73.99,.jpg");
  CHECK(q[0].x == 620000);
  std::ofstream("word.csv") << "x,y,heading\n620000,5735000,north\n";
  CHECK_THROWS_WITH(readCsvPoses("word.csv", YawConvention::kCompass, false),
                    Catch::StartsWith("poses: word.csv:2: heading"));
}

#include <GeographicLib/Geodesic.hpp>

TEST_CASE("GPX poses: headings stay within a track segment, errors name the line", "[poses][gpx]") {
  // A real GPSBabel track with two <trk> (rgdal's test_trk2.gpx, tests/data/gpx): 19 points on
  // one, 8 on the other, 47 km apart. The last point of the first track heads as it arrived
  // (~273 deg), not towards the first point of the second track (234.6 deg).
  // Point 25 lies 0.62 m from point 24: within the default 1 m step, it is dropped.
  CHECK(readGpxPoses(cvml::test::dataDir() / "gpx/test_trk2.gpx", 0.0).size() == 27);
  const auto pts = readGpxPoses(cvml::test::dataDir() / "gpx/test_trk2.gpx");
  REQUIRE(pts.size() == 26);
  CHECK(pts[23].ground == "trkpt24");
  CHECK(pts[24].ground == "trkpt26");
  const auto& g = GeographicLib::Geodesic::WGS84();
  double s12 = 0, azi1 = 0, azi2 = 0;
  g.Inverse(pts[17].y, pts[17].x, pts[18].y, pts[18].x, s12, azi1, azi2);
  CHECK(pts[18].heading_deg == Approx(azi2 < 0 ? azi2 + 360 : azi2).margin(1e-9));
  CHECK(pts[18].heading_deg == Approx(273).margin(2));
  g.Inverse(pts[18].y, pts[18].x, pts[19].y, pts[19].x, s12, azi1, azi2);
  CHECK(s12 > 40e3);                                         // the gap between the tracks: 47 km
  CHECK(std::abs(pts[18].heading_deg - (azi1 + 360)) > 30);  // 234.6 deg: across the gap
  // The second track's first point heads to its own second point.
  g.Inverse(pts[19].y, pts[19].x, pts[20].y, pts[20].x, s12, azi1, azi2);
  CHECK(pts[19].heading_deg == Approx(azi1 < 0 ? azi1 + 360 : azi1).margin(1e-9));
  // Lines of the <trkpt> tags (grep -n '<trkpt' test_trk2.gpx: 16 ... 114, 117, 126, 130, ... 165).
  CHECK(pts[0].line == 16);
  CHECK(pts[18].line == 117);
  CHECK(pts[19].line == 126);
  CHECK(pts[25].line == 165);
  CHECK(pts[19].ground == "trkpt20");

  // Segments within one track, a namespace prefix, a comment that looks like a point.
  std::ofstream("seg.gpx") << "<?xml version=\"1.0\"?>\n<g:gpx xmlns:g=\"http://www.topografix.com/GPX/1/1\">\n"
                              "<!-- <trkpt lat=\"1\" lon=\"1\"/> -->\n<g:trk><g:trkseg>\n"
                              "<g:trkpt lat=\"52.0000\" lon=\"4.0000\"/>\n<g:trkpt lat=\"52.0010\" lon=\"4.0000\"/>\n"
                              "</g:trkseg><g:trkseg>\n"
                              "<g:trkpt lat=\"52.0010\" lon=\"4.0100\"/>\n<g:trkpt lat=\"52.0010\" lon=\"4.0200\"/>\n"
                              "</g:trkseg></g:trk></g:gpx>\n";
  const auto s = readGpxPoses("seg.gpx");
  REQUIRE(s.size() == 4);
  CHECK(s[0].heading_deg == Approx(0).margin(1e-6));   // north
  CHECK(s[1].heading_deg == Approx(0).margin(1e-6));   // arrival from the south, not east to segment 2
  CHECK(s[2].heading_deg == Approx(90).margin(0.01));  // east
  CHECK(s[3].heading_deg == Approx(90).margin(0.01));
  CHECK(s[2].line == 8);

  // A segment of one point has no heading: left out (with a warning), the rest kept.
  std::ofstream("one.gpx")
      << "<gpx><trk><trkseg><trkpt lat=\"52\" lon=\"4\"/></trkseg>\n"
         "<trkseg><trkpt lat=\"52\" lon=\"4.01\"/><trkpt lat=\"52\" lon=\"4.02\"/></trkseg></trk></gpx>\n";
  CHECK(readGpxPoses("one.gpx").size() == 2);

  struct Bad {
    std::string text, message;
  };
  for (const Bad& b : std::vector<Bad>{
           {"<gpx><trk><trkseg>\n<trkpt lat=\"52\"/>\n<trkpt lat=\"52\" lon=\"4\"/></trkseg></trk></gpx>",
            "poses: bad.gpx:2: track point 1 has no lon"},
           {"<gpx><trk><trkseg>\n<trkpt lat=\"52\" lon=\"4\"/>\n\n<trkpt lat=\"north\" "
            "lon=\"4\"/></trkseg></trk></gpx>",
            "poses: bad.gpx:4: track point 2: lat=\"north\" is not a number"},
           {"<gpx><trk><trkseg>\n<trkpt lat=\"52\" lon=\"4\"/>\n<trkpt lat=\"95\" lon=\"4\"/></trkseg></trk></gpx>",
            "poses: bad.gpx:3: track point 2 (lat 95, lon 4) is not a WGS84 position"},
           {"<gpx><trk><trkseg>\n<trkpt lat=\"52\" lon=\"4\"/>\n<trkpt lat=\"52\" lon=\"5\"></trkseg></trk></gpx>",
            "poses: bad.gpx:3: not valid XML (mismatched tag)"},
           {"<gpx><trk><trkseg><trkpt lat=\"52\" lon=\"4\"/></trkseg></trk></gpx>",
            "poses: bad.gpx: fewer than 2 track points (<trkpt>)"},
           {"", "poses: bad.gpx:1: not valid XML (no element found)"},
       }) {
    std::ofstream("bad.gpx", std::ios::trunc) << b.text;
    INFO(b.text);
    CHECK_THROWS_WITH(readGpxPoses("bad.gpx"), b.message);
  }
}

TEST_CASE("list and lookup writers reproduce the real release's lines byte for byte", "[robotcar]") {
  // The writers compose what readRobotCarList/readRobotCarLookup read: the real excerpt's lines,
  // rebuilt from (date, easting, northing, timestamp) alone, must come out as released.
  const auto dir = cvml::test::dataDir() / "oxford_split";
  const auto list = readRobotCarList(dir / "test1_j_head300.txt");
  const auto lookup = readRobotCarLookup(dir / "lookup_test1_head300.txt");
  const auto list_text = cvml::readLines(dir / "test1_j_head300.txt", "t");
  const auto lookup_text = cvml::readLines(dir / "lookup_test1_head300.txt", "t");
  REQUIRE(list.size() == list_text.size());
  REQUIRE(lookup.size() == lookup_text.size());
  std::map<std::string, std::int64_t> time_of;
  for (const auto& l : lookup) time_of[l.ground] = l.timestamp_us;
  for (std::size_t i = 0; i < list.size(); ++i) {
    const RobotCarEntry e = robotCarEntry(list[i].traversal, list[i].easting_m, list[i].northing_m);
    CHECK(e.ground == list[i].ground);
    CHECK(e.satellite == list[i].satellite);
    CHECK(formatRobotCarListLine(e) == list_text[i] + "\n");
  }
  for (std::size_t i = 0; i < lookup.size(); ++i) {
    RobotCarEntry e;
    e.ground = lookup[i].ground;
    e.traversal = lookup[i].ground.substr(0, lookup[i].ground.find('/'));
    CHECK(formatRobotCarLookupLine(robotCarLookup(e, lookup[i].timestamp_us)) == lookup_text[i] + "\n");
  }
  CHECK_THROWS_WITH(robotCarEntry("../x", 1, 2), "robotcar: traversal name '../x' must be a plain name");
  CHECK_THROWS_WITH(robotCarEntry("", 1, 2), "robotcar: traversal name '' must be a plain name");
  CHECK_THROWS_WITH(robotCarEntry("a/b", 1, 2), "robotcar: traversal name 'a/b' must be a plain name");
}

TEST_CASE("traversal CSV: the writer's text reads back to the same poses, bad rows name file:line", "[robotcar]") {
  std::vector<TraversalPose> poses(3);
  poses[0] = {1439562296582428LL, 619787.1450088092, 5734845.910437141, -3.0915926535897933, true, 0};
  poses[1] = {1439562296832428LL, 619788.25, 5734846.5, 0.1 + 0.2, false, 0};
  poses[2] = {1439562297082428LL, 619790.0, 5734847.0, 3.141592653589793, true, 0};
  { std::ofstream("trav.csv") << formatTraversalCsv(poses); }
  const auto back = readTraversalCsv("trav.csv");
  REQUIRE(back.size() == 3);
  for (std::size_t i = 0; i < 3; ++i) {
    CHECK(back[i].timestamp_us == poses[i].timestamp_us);
    CHECK(back[i].easting_m == poses[i].easting_m);  // exact: shortest round-trip decimals
    CHECK(back[i].northing_m == poses[i].northing_m);
    CHECK(back[i].yaw_rad == poses[i].yaw_rad);
    CHECK(back[i].kept == poses[i].kept);
    CHECK(back[i].line == i + 2);
  }
  // Any column order, no kept column, rows out of time order are sorted.
  { std::ofstream("t2.csv") << "yaw_rad,northing,easting,timestamp_us\n0.5,2,1,20\n-0.5,4,3,10\n"; }
  const auto t2 = readTraversalCsv("t2.csv");
  REQUIRE(t2.size() == 2);
  CHECK(t2[0].timestamp_us == 10);
  CHECK(t2[0].easting_m == 3);
  CHECK(t2[0].line == 3);
  CHECK_FALSE(t2[0].kept);
  { std::ofstream("t3.csv") << "timestamp_us,easting,northing,yaw_rad\n10,1,2,0\n10,3,4,0\n"; }
  CHECK_THROWS_WITH(readTraversalCsv("t3.csv"), "robotcar: t3.csv:3: timestamp 10 repeats line 2");
  { std::ofstream("t4.csv") << "timestamp_us,easting,northing,yaw_rad\n10,1,2,4\n"; }
  CHECK_THROWS_WITH(readTraversalCsv("t4.csv"), "robotcar: t4.csv:2: yaw_rad 4 is outside [-pi, pi]");
  { std::ofstream("t5.csv") << "timestamp_us,easting,northing,yaw_rad,kept\n10,1,2,0,2\n"; }
  CHECK_THROWS_WITH(readTraversalCsv("t5.csv"), "robotcar: t5.csv:2: kept must be 0 or 1, got 2");
}
