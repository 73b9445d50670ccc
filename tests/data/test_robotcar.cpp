#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <vector>

#include "cvml/common/error.hpp"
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
  {
    std::ofstream f("bad.txt");
    f << "a/ground/1_2.png a/satellite/1_2.png 1 2\n";
    f << "../x/ground/1_2.png a/satellite/1_2.png 1 2\n";
  }
  CHECK_THROWS_WITH(readRobotCarList("bad.txt"),
                    "robotcar: bad.txt:2: path '../x/ground/1_2.png' must be relative and must not "
                    "contain '..'");
  {
    std::ofstream f("bad2.txt");
    f << "a/ground/1_2.png a/satellite/1_2.png 1\n";
  }
  CHECK_THROWS_WITH(readRobotCarList("bad2.txt"),
                    "robotcar: bad2.txt:1: expected 4 fields (ground satellite easting northing), got 3");
  {
    std::ofstream f("bad3.txt");
    f << "a/ground/1_2.png a/satellite/1_2.png 1 nan\n";
  }
  CHECK_THROWS_WITH(readRobotCarList("bad3.txt"),
                    "robotcar: bad3.txt:1: northing: expected a finite number, got 'nan'");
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
  std::ofstream("word.csv") << "x,y,heading\n620000,5735000,north\n";
  CHECK_THROWS_WITH(readCsvPoses("word.csv", YawConvention::kCompass, false), Catch::StartsWith("poses: word.csv:2: heading"));
}
