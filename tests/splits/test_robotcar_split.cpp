#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "cvml/data/robotcar.hpp"
#include "cvml/splits/robotcar_split.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml::splits;

namespace {
std::vector<std::string> dates(const fs::path& traversals) {
  std::vector<std::string> d;
  for (auto& e : fs::directory_iterator(traversals)) d.push_back(e.path().stem().string());
  std::sort(d.begin(), d.end());
  return d;
}
}  // namespace

TEST_CASE("real lists: the published counts and >= 5 m spacing in time order", "[robotcar_split][real]") {
  cvml::test::requireSharedData();
  const auto s = robotCarListStats(cvml::test::sharedDataDir() / "oxford_split");
  CHECK(s["training.txt"]["lines"] == 17067);
  CHECK(s["validation.txt"]["lines"] == 1698);
  CHECK(s["test1_j.txt"]["lines"] == 1673);
  CHECK(s["test2_j.txt"]["lines"] == 1708);
  CHECK(s["test3_j.txt"]["lines"] == 1708);
  CHECK(s["test_yaw.npy"]["values"] == 5089);
  CHECK(s["training.txt"]["traversals"].size() == 11);
  for (const char* l : {"training.txt", "validation.txt", "test1_j.txt", "test2_j.txt", "test3_j.txt"}) {
    INFO(l);
    CHECK(s[l]["spacing_order"] == "time (lookup timestamps)");
    CHECK(s[l]["spacing"]["below_min_spacing"] == 0);
    CHECK(s[l]["spacing"]["median_m"].get<double>() == Approx(5.28).margin(0.05));
  }
}

TEST_CASE("synthetic traversals: min-spacing selection reproduces cvml-synth's lists", "[robotcar_split]") {
  const fs::path rc = cvml::test::synthSmall() / "robotcar";
  const auto d = dates(rc / "traversals");
  REQUIRE(d.size() == 6);
  // cvml-synth's roles: the two earliest dates train, then validation, then three tests.
  RobotCarSplitOptions o;
  o.traversals = rc / "traversals";
  o.output = "out";
  o.roles = {{d[0], RobotCarRole::kTraining}, {d[1], RobotCarRole::kTraining}, {d[2], RobotCarRole::kValidation},
             {d[3], RobotCarRole::kTest},     {d[4], RobotCarRole::kTest},     {d[5], RobotCarRole::kTest}};
  const auto m = runRobotCarSplit(o);
  for (const char* list : {"training.txt", "validation.txt", "test1_j.txt", "test2_j.txt", "test3_j.txt"}) {
    INFO(list);
    const auto mine = cvml::data::readRobotCarList(fs::path("out") / list);
    const auto synth = cvml::data::readRobotCarList(rc / list);
    std::set<std::string> a, b;
    for (const auto& e : mine) a.insert(e.ground);
    for (const auto& e : synth) b.insert(e.ground);
    CHECK(a == b);
  }
  CHECK(cvml::data::readNpy1D("out/train_yaw.npy").size() == cvml::data::readNpy1D(rc / "train_yaw.npy").size());
  CHECK(cvml::data::readNpy1D("out/test_yaw.npy").size() == cvml::data::readNpy1D(rc / "test_yaw.npy").size());
  // Stats of what we wrote: >= 5 m between consecutive selected poses, traversals disjoint.
  const auto s = robotCarListStats("out");
  CHECK(s["training.txt"]["spacing"]["below_min_spacing"] == 0);
  CHECK(s["training.txt"]["traversals"].size() == 2);
  // Same inputs, same bytes.
  o.output = "again";
  runRobotCarSplit(o);
  for (const char* f : {"training.txt", "lookup_test.txt", "test_yaw.npy"})
    CHECK(cvml::readFile(fs::path("out") / f, "t") == cvml::readFile(fs::path("again") / f, "t"));
  CHECK(cvml::test::reproducibleReport("out/manifest.json") == cvml::test::reproducibleReport("again/manifest.json"));
}

TEST_CASE("robotcar split refuses leakage and bad tracks", "[robotcar_split]") {
  const fs::path rc = cvml::test::synthSmall() / "robotcar";
  const auto d = dates(rc / "traversals");
  RobotCarSplitOptions o;
  o.traversals = rc / "traversals";
  o.output = "out";
  o.roles = {{d[0], RobotCarRole::kTraining}, {d[0], RobotCarRole::kTest}};
  CHECK_THROWS_WITH(runRobotCarSplit(o), Catch::Contains("is given two roles"));
  fs::create_directory("t");
  std::ofstream("t/a.csv") << "timestamp_us,easting,northing,yaw_rad\n1,2,3,0.5\n2,4,5,nan\n";
  o.traversals = "t";
  o.roles = {{"a", RobotCarRole::kTraining}};
  CHECK_THROWS_WITH(runRobotCarSplit(o), "robotcar: t/a.csv:3: yaw_rad: expected a finite number, got 'nan'");
  std::ofstream("t/b.csv") << "time,x,y\n";
  o.roles = {{"b", RobotCarRole::kTraining}};
  CHECK_THROWS_WITH(
      runRobotCarSplit(o),
      Catch::Contains(
          "t/b.csv:1: the header needs column(s) timestamp_us, easting, northing, yaw_rad (it has: time, x, y)"));
  o.roles = {{"missing", RobotCarRole::kTraining}};
  CHECK_THROWS_WITH(runRobotCarSplit(o), "split: traversal missing: t/missing.csv not found");
  CHECK_FALSE(fs::exists("out"));
  // A list whose yaw file is short.
  fs::create_directory("lists");
  fs::copy_file(rc / "validation.txt", "lists/validation.txt");
  cvml::data::writeNpy1D("lists/val_yaw.npy", {0.1, 0.2}, false);
  CHECK_THROWS_WITH(robotCarListStats("lists"), Catch::Contains("2 yaw values for"));
}
