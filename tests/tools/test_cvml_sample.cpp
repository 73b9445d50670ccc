#include <algorithm>
#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "cvml/common/csv.hpp"
#include "cvml/common/hash.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using cvml::test::runCommand;

namespace {
std::string tool() {
  return (cvml::test::toolsDir() / "cvml-sample").string();
}
fs::path mapPath() {
  return cvml::test::synthSmall() / "world/satellite.tif";
}
int lines(const std::string& s) {
  return static_cast<int>(std::count(s.begin(), s.end(), '\n'));
}
// The synthetic RobotCar lists and yaw files (no images) in ./rc.
void copyLists() {
  fs::remove_all("rc");
  fs::create_directory("rc");
  for (auto& e : fs::directory_iterator(cvml::test::synthSmall() / "robotcar"))
    if (e.is_regular_file()) fs::copy_file(e.path(), fs::path("rc") / e.path().filename());
}
std::string base() {
  return tool() + " --split robotcar --root rc --map " + mapPath().string() + " --quiet";
}
}  // namespace

TEST_CASE("cvml-sample: same seed, byte-identical manifests and patches whatever --threads", "[cvml-sample]") {
  copyLists();
  REQUIRE(runCommand(base() + " --splits training,test1 --resize 256 --threads 1 -o a").exit_code == 0);
  REQUIRE(runCommand(base() + " --splits training,test1 --resize 256 --threads 2 -o b").exit_code == 0);
  for (const char* f :
       {"training/manifest.csv", "test1/manifest.csv", "training/0.png", "training/17.png", "test1/5.png"})
    CHECK(cvml::readFile(fs::path("a") / f, "t") == cvml::readFile(fs::path("b") / f, "t"));
  // report.json (cvml/common/report.hpp): the map and the pose files with their hashes, the
  // manifest with its own; the same whatever --threads, timings aside.
  CHECK(cvml::test::reproducibleReport("a/training/report.json") ==
        cvml::test::reproducibleReport("b/training/report.json"));
  const auto rep = nlohmann::json::parse(cvml::readFile("a/training/report.json", "t"));
  CHECK(rep["tool"] == "cvml-sample");
  REQUIRE(rep["inputs"].size() == 3);
  CHECK(rep["inputs"][0]["role"] == "map");
  CHECK(rep["inputs"][0]["sha256"] == cvml::sha256HexOfFile(mapPath(), "t"));
  CHECK(rep["inputs"][1]["path"] == "rc/training.txt");
  CHECK(rep["inputs"][1]["sha256"] == cvml::sha256HexOfFile("rc/training.txt", "t"));
  CHECK(rep["inputs"][2]["path"] == "rc/train_yaw.npy");
  REQUIRE(rep["outputs"].size() == 1);
  CHECK(rep["outputs"][0]["path"] == "manifest.csv");
  CHECK(rep["outputs"][0]["sha256"] == cvml::sha256HexOfFile("a/training/manifest.csv", "t"));
  CHECK(rep["outputs"][0]["rows"] == lines(cvml::readFile("a/training/manifest.csv", "t")) - 1);
  CHECK(rep["options"]["patch_size_px"] == 256);
  CHECK(rep["options"]["mode"] == "train");
  // A test split's poses come from every test list (its slice of test_yaw.npy depends on them all).
  const auto rep1 = nlohmann::json::parse(cvml::readFile("a/test1/report.json", "t"));
  CHECK(rep1["inputs"].back()["path"] == "rc/test_yaw.npy");
  CHECK(rep1["options"]["mode"] == "test");
  REQUIRE(runCommand(base() + " --splits training --resize 256 --seed 7 -o c").exit_code == 0);
  CHECK(cvml::readFile("a/training/manifest.csv", "t") != cvml::readFile("c/training/manifest.csv", "t"));
  // A dry run gives the same manifest (checksums included) without images.
  REQUIRE(runCommand(base() + " --splits training --resize 256 --dry-run -o d").exit_code == 0);
  CHECK(cvml::readFile("d/training/manifest.csv", "t") == cvml::readFile("a/training/manifest.csv", "t"));
  CHECK_FALSE(fs::exists("d/training/0.png"));
}

TEST_CASE("cvml-sample: orientation mode writes 16 patches per pose", "[cvml-sample]") {
  copyLists();
  REQUIRE(runCommand(base() + " --splits test2 --mode orientations --resize 64 -o o").exit_code == 0);
  const auto m = cvml::readLines("o/test2/manifest.csv", "t");
  CHECK((m.size() - 1) % 16 == 0);
  CHECK(fs::exists("o/test2/0_15.png"));
}

TEST_CASE("cvml-sample bad input: exit 1, one line naming file and line, nothing written", "[cvml-sample]") {
  SECTION("missing yaw file") {
    copyLists();
    fs::remove("rc/val_yaw.npy");
    const auto r = runCommand(base() + " --splits validation -o out");
    CHECK(r.exit_code == 1);
    CHECK(r.err == "cvml-sample: poses: rc/val_yaw.npy: yaw file not found\n");
  }
  SECTION("length mismatch") {
    copyLists();
    auto yaw = cvml::data::readNpy1D("rc/val_yaw.npy");
    yaw.pop_back();
    cvml::data::writeNpy1D("rc/val_yaw.npy", yaw, true);
    const auto r = runCommand(base() + " --splits validation -o out");
    CHECK(r.exit_code == 1);
    CHECK(r.err.find("rc/val_yaw.npy: " + std::to_string(yaw.size()) + " yaw values for the " +
                     std::to_string(yaw.size() + 1) + " lines of rc/validation.txt") != std::string::npos);
  }
  SECTION("NaN yaw") {
    copyLists();
    auto yaw = cvml::data::readNpy1D("rc/val_yaw.npy");
    yaw[3] = std::nan("");
    cvml::data::writeNpy1D("rc/val_yaw.npy", yaw, true);
    const auto r = runCommand(base() + " --splits validation -o out");
    CHECK(r.exit_code == 1);
    CHECK(r.err.find("rc/val_yaw.npy: value 3 (for rc/validation.txt:4) is nan") != std::string::npos);
  }
  SECTION("pose off the map") {
    copyLists();
    auto l = cvml::readLines("rc/validation.txt", "t");
    l[6] = "d/ground/1_2.png d/satellite/1_2.png 600000 5700000";
    std::ofstream f("rc/validation.txt");
    for (auto& s : l) f << s << "\n";
    f.close();
    const auto r = runCommand(base() + " --splits validation -o out");
    CHECK(r.exit_code == 1);
    CHECK(r.err.find("rc/validation.txt:7: pose (600000, 5700000) is outside the map") != std::string::npos);
  }
  SECTION("../ in a list path") {
    copyLists();
    auto l = cvml::readLines("rc/validation.txt", "t");
    l[1] = "../" + l[1];
    std::ofstream f("rc/validation.txt");
    for (auto& s : l) f << s << "\n";
    f.close();
    const auto r = runCommand(base() + " --splits validation -o out");
    CHECK(r.exit_code == 1);
    CHECK(r.err.find("rc/validation.txt:2: path '../") != std::string::npos);
  }
  SECTION("a patch leaving the map") {
    copyLists();
    const auto r = runCommand(base() + " --splits validation --size 3000 -o out");
    CHECK(r.exit_code == 1);
    CHECK(r.err.find("leaves the map or meets nodata") != std::string::npos);
    CHECK(runCommand(base() + " --splits validation --size 3000 --resize 100 --edge pad -o padded").exit_code == 0);
  }
  SECTION("a RobotCar list given as --poses: the help and the error point to --split robotcar") {
    copyLists();
    const auto r = runCommand(tool() + " --poses rc/validation.txt --map " + mapPath().string() + " -o out");
    CHECK(r.exit_code == 1);
    CHECK(r.err ==
          "cvml-sample: sample: rc/validation.txt: pose files must be .csv or .gpx (use --split robotcar for lists)\n");
    const auto help = runCommand(tool() + " --help");
    CHECK_THAT(help.out, Catch::Contains(".gpx (RobotCar lists: --split robotcar --root)"));
    CHECK_THAT(help.out, !Catch::Contains("or a RobotCar list"));
  }
  SECTION("an unknown enum value is a usage error listing the names, and --help shows them with the default") {
    copyLists();
    const auto r = runCommand(base() + " --splits validation --edge bogus -o out");
    CHECK(r.exit_code == 2);
    CHECK_THAT(r.err, Catch::StartsWith("cvml-sample: --edge: 'bogus' is not error, skip or pad\n"));
    const auto m = runCommand(base() + " --splits validation --mode Train -o out");  // names are exact
    CHECK(m.exit_code == 2);
    CHECK_THAT(m.err, Catch::StartsWith("cvml-sample: --mode: 'Train' is not train, test or orientations\n"));
    const auto help = runCommand(tool() + " --help");
    CHECK_THAT(help.out, Catch::Contains("--edge TEXT:{error,skip,pad}=error"));
    CHECK_THAT(help.out, Catch::Contains("--mode TEXT:{train,test,orientations}\n"));  // no default: per split
    CHECK_THAT(help.out, !Catch::Contains("--manifest-only"));
  }
  SECTION("--threads beyond 1024") {
    copyLists();
    const auto r = runCommand(base() + " --splits validation --threads 100000 -o out");
    CHECK(r.exit_code == 2);
    CHECK_THAT(r.err, Catch::StartsWith("cvml-sample: --threads: Value 100000 not in range 0 to 1024"));
  }
  CHECK(lines(runCommand("true").err) == 0);
  CHECK_FALSE(fs::exists("out"));
  for (auto& e : fs::directory_iterator(".")) CHECK(e.path().filename().string().find("cvml-tmp") == std::string::npos);
}

TEST_CASE("cvml-sample: GPX and CSV poses", "[cvml-sample]") {
  // A short GPX drive across the synthetic world (east along its middle).
  const auto world = nlohmann::json::parse(cvml::readFile(cvml::test::synthSmall() / "world/world.json", "t"));
  const double lat0 = world["bounds_latlon"][0][0].get<double>(), lon0 = world["bounds_latlon"][0][1].get<double>();
  const double lat1 = world["bounds_latlon"][1][0].get<double>(), lon1 = world["bounds_latlon"][1][1].get<double>();
  std::ofstream g("t.gpx");
  g << "<?xml version=\"1.0\"?>\n<gpx version=\"1.1\"><trk><trkseg>\n";
  for (int i = 0; i < 20; ++i)
    g << "<trkpt lat=\"" << cvml::formatDouble(0.5 * (lat0 + lat1)) << "\" lon=\""
      << cvml::formatDouble(lon0 + (0.3 + 0.02 * i) * (lon1 - lon0)) << "\"><time>2020-01-01T00:00:" << 10 + i
      << "Z</time></trkpt>\n";
  g << "</trkseg></trk></gpx>\n";
  g.close();
  const auto r =
      runCommand(tool() + " --poses t.gpx --map " + mapPath().string() + " --mode test --resize 128 -o g --quiet");
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  const auto m = cvml::readLines("g/t/manifest.csv", "t");
  REQUIRE(m.size() == 21);
  // Heading east: the patch is turned so that east is up; GPX positions are (lon, lat).
  CHECK(cvml::split(m[1], ',')[4] == "0");
  std::ofstream c("p.csv");
  c << "ground,x,y,heading\nа.png,1,2,90\n";
  c.close();
  const auto bad = runCommand(tool() + " --poses p.csv --map " + mapPath().string() + " -o h");
  CHECK(bad.exit_code == 1);
}

TEST_CASE("cvml-sample --split vigor: per-city manifests, camera pixels, resized images", "[cvml-sample]") {
  const fs::path root = cvml::test::synthSmall() / "vigor";
  const auto r = runCommand(tool() + " --split vigor --root " + root.string() +
                            " --resize 320 --cities NewYork,Chicago -o v --quiet");
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  const auto lines = cvml::readLines("v/NewYork/manifest.csv", "t");
  REQUIRE(lines.at(0) == "panorama,satellite,kind,cam_x,cam_y,mpp");
  const auto split_lines = cvml::readLines(root / "splits/NewYork/pano_label_balanced__corrected.txt", "t");
  REQUIRE(lines.size() == 1 + 4 * split_lines.size());
  // Row 1 = the first line's positive: camera at ((320 - c) / 2, (320 + r) / 2) in the 320 px image.
  const auto f = cvml::parseCsvRecord(lines[1], "test", "csv");
  const auto t = cvml::splitWhitespace(split_lines[0]);
  REQUIRE(f.size() == 6);
  CHECK(f[0] == std::string(t[0]));
  CHECK(f[2] == "positive");
  CHECK(cvml::parseDouble(f[3], "t", "x") == (320 - cvml::parseDouble(t[3], "t", "c")) / 2);
  CHECK(cvml::parseDouble(f[4], "t", "y") == (320 + cvml::parseDouble(t[2], "t", "r")) / 2);
  CHECK(cvml::parseDouble(f[5], "t", "mpp") == Approx(0.113248 * 2));
  CHECK(fs::exists(fs::path("v/NewYork/satellite") / std::string(t[1])));
  CHECK_FALSE(fs::exists("v/Seattle"));
  // v/report.json: the split files read, the manifests written, with their hashes.
  const auto rep = nlohmann::json::parse(cvml::readFile("v/report.json", "t"));
  CHECK(rep["tool"] == "cvml-sample");
  CHECK(rep["options"]["cities"] == nlohmann::json({"NewYork", "Chicago"}));
  REQUIRE(rep["inputs"].size() == 2);
  CHECK(rep["inputs"][0]["path"] == "splits/NewYork/pano_label_balanced__corrected.txt");
  CHECK(rep["inputs"][0]["sha256"] ==
        cvml::sha256HexOfFile(root / "splits/NewYork/pano_label_balanced__corrected.txt", "t"));
  REQUIRE(rep["outputs"].size() == 2);
  CHECK(rep["outputs"][0]["path"] == "NewYork/manifest.csv");
  CHECK(rep["outputs"][0]["sha256"] == cvml::sha256HexOfFile("v/NewYork/manifest.csv", "t"));
  CHECK(rep["pairs"] == (lines.size() - 1) + (cvml::readLines("v/Chicago/manifest.csv", "t").size() - 1));
}
