#include <unistd.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/vigor.hpp"
#include "cvml/splits/vigor_split.hpp"
#include "split_fixtures.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml::splits;

namespace {
// A private copy of the real-data excerpt (tests/data/vigor), to modify.
fs::path copyExcerpt() {
  fs::remove_all("vigor");  // SECTIONs re-enter the test case in the same folder
  fs::copy(cvml::test::dataDir() / "vigor", "vigor", fs::copy_options::recursive);
  return "vigor";
}

VigorSplitOptions excerptOptions(const fs::path& root, const fs::path& out) {
  VigorSplitOptions o;
  o.root = root;
  o.output = out;
  o.cities = {"NewYork", "Seattle", "Chicago"};
  return o;
}

void replaceInFile(const fs::path& p, std::size_t line_index, const std::string& new_line) {
  auto lines = cvml::readLines(p, "test");
  lines.at(line_index) = new_line;
  std::ofstream f(p, std::ios::trunc);
  for (const auto& l : lines) f << l << "\n";
}

std::string field(const std::string& line, std::size_t i) {
  return std::string(cvml::splitWhitespace(line).at(i));
}
}  // namespace

TEST_CASE("excerpt: counts follow ceil(0.2 n), outputs are VIGOR lines", "[vigor_split]") {
  const auto root = copyExcerpt();
  const auto r = runVigorSplit(excerptOptions(root, "out"));
  const auto& c = r.manifest["counts"];
  CHECK(c["same_area"]["train"]["total"] == 288);  // 360 - ceil(72)
  CHECK(c["same_area"]["val"]["total"] == 72);
  CHECK(c["same_area"]["test"]["total"] == 360);
  CHECK(c["tuning"]["train"]["total"] == 96);
  CHECK(c["tuning"]["val"]["total"] == 24);
  CHECK_FALSE(c.contains("cross_area"));  // needs all four cities
  CHECK(c["same_area"]["test"]["NewYork"]["semi_positives"] == 360);
  CHECK(r.warnings == 0);
  // Every output line is one of the input lines, byte for byte.
  const auto in = cvml::readLines(root / "splits/NewYork/same_area_balanced_train__corrected.txt", "t");
  const auto val = cvml::readLines("out/tuning/val.txt", "t");
  for (const auto& l : val) CHECK(std::find(in.begin(), in.end(), l) != in.end());
  CHECK(fs::exists("out/manifest.json"));
  CHECK(cvml::readLines("out/same_area/train.samples.csv", "t").size() == 289);
}

TEST_CASE("same inputs and seed give byte-identical outputs, another seed differs", "[vigor_split]") {
  const auto root = copyExcerpt();
  runVigorSplit(excerptOptions(root, "a"));
  runVigorSplit(excerptOptions(root, "b"));
  auto o = excerptOptions(root, "c");
  o.seed = 43;
  runVigorSplit(o);
  for (const char* f : {"same_area/train.txt", "same_area/val.txt", "tuning/val.txt"})
    CHECK(cvml::readFile(fs::path("a") / f, "t") == cvml::readFile(fs::path("b") / f, "t"));
  CHECK(cvml::test::reproducibleReport("a/manifest.json") == cvml::test::reproducibleReport("b/manifest.json"));
  CHECK(cvml::readFile("a/same_area/val.txt", "t") != cvml::readFile("c/same_area/val.txt", "t"));
}

TEST_CASE("compat seed reproduces sklearn's membership on the excerpt", "[vigor_split]") {
  const auto root = copyExcerpt();
  auto o = excerptOptions(root, "out");
  o.cities = {"NewYork"};
  o.algorithm = ValAlgorithm::kSeed;
  runVigorSplit(o);
  const auto lines = cvml::readLines(root / "splits/NewYork/same_area_balanced_train__corrected.txt", "t");
  const auto [test, train] = readSklearnFixture(cvml::test::dataDir() / "splits/sklearn_split_120.txt");
  const auto val = cvml::readLines("out/tuning/val.txt", "t");
  REQUIRE(val.size() == test.size());
  for (std::size_t i = 0; i < test.size(); ++i) CHECK(val[i] == lines[test[i]]);
}

TEST_CASE("real New York: tuning 11108/2777, seed membership identical to sklearn", "[vigor_split][real]") {
  cvml::test::requireSharedData();
  VigorSplitOptions o;
  o.root = cvml::test::sharedDataDir() / "vigor_splits";
  o.output = "ny";
  o.cities = {"NewYork"};
  o.algorithm = ValAlgorithm::kSeed;
  const auto r = runVigorSplit(o);
  CHECK(r.manifest["counts"]["tuning"]["train"]["total"] == 11108);
  CHECK(r.manifest["counts"]["tuning"]["val"]["total"] == 2777);
  const auto lines = cvml::readLines(o.root / "NewYork/same_area_balanced_train__corrected.txt", "t");
  const auto [test, train] = readSklearnFixture(cvml::test::dataDir() / "splits/sklearn_split_13885.txt");
  const auto val = cvml::readLines("ny/tuning/val.txt", "t");
  const auto tr = cvml::readLines("ny/tuning/train.txt", "t");
  REQUIRE(val.size() == 2777);
  REQUIRE(tr.size() == 11108);
  for (std::size_t i = 0; i < test.size(); ++i) REQUIRE(val[i] == lines[test[i]]);
  for (std::size_t i = 0; i < train.size(); ++i) REQUIRE(tr[i] == lines[train[i]]);
}

TEST_CASE("real three cities: geometry checks pass, counts follow the rule", "[vigor_split][real]") {
  cvml::test::requireSharedData();
  VigorSplitOptions o;
  o.root = cvml::test::sharedDataDir() / "vigor_splits";
  o.output = "three";
  o.cities = {"NewYork", "Seattle", "Chicago"};
  const auto r = runVigorSplit(o);  // not lenient: any violation would throw
  CHECK(r.warnings == 0);
  const auto& c = r.manifest["counts"]["same_area"];
  const std::size_t n = 13885 + 11876 + 12740;
  const auto n_val = static_cast<std::size_t>(std::ceil(0.2 * n));
  CHECK(c["val"]["total"] == n_val);
  CHECK(c["train"]["total"] == n - n_val);
  CHECK(c["test"]["total"] == 13884 + 11875 + 12739);
  const auto& g = r.manifest["geometry"]["NewYork/same_area_balanced_test__corrected.txt"];
  CHECK(g["names_vs_labels_max_px"].get<double>() == Approx(6.7).margin(0.05));
  CHECK(g["names_vs_labels_median_px"].get<double>() > 2.0);
  CHECK(g["names_vs_labels_median_px"].get<double>() < 3.0);
}

TEST_CASE("a duplicate panorama across train and test is caught", "[vigor_split]") {
  const auto root = copyExcerpt();
  const fs::path train = root / "splits/Seattle/same_area_balanced_train__corrected.txt";
  const fs::path test = root / "splits/Seattle/same_area_balanced_test__corrected.txt";
  const auto test_lines = cvml::readLines(test, "t");
  replaceInFile(train, 5, test_lines[9]);
  const std::string pano = field(test_lines[9], 0);
  try {
    runVigorSplit(excerptOptions(root, "out"));
    FAIL("expected a leakage error");
  } catch (const cvml::Error& e) {
    const std::string msg = e.what();
    CHECK(msg.find("same_area: panorama " + pano + " is in both") != std::string::npos);
    CHECK(msg.find("Seattle line 10") != std::string::npos);
  }
  CHECK_FALSE(fs::exists("out"));
}

TEST_CASE("bad inputs: clear errors with file and line, nothing written", "[vigor_split]") {
  const auto root = copyExcerpt();
  const fs::path f = root / "splits/Chicago/same_area_balanced_test__corrected.txt";
  const auto lines = cvml::readLines(f, "t");
  const std::string where = f.string() + ":4: ";

  SECTION("12 fields") {
    replaceInFile(f, 3, lines[3].substr(0, lines[3].rfind(' ')));
    CHECK_THROWS_WITH(runVigorSplit(excerptOptions(root, "out")),
                      "vigor: " + where + "expected 13 fields (panorama and 4 x satellite r c), got 12");
  }
  SECTION("non-numeric offset") {
    auto t = cvml::splitWhitespace(lines[3]);
    std::string l;
    for (std::size_t i = 0; i < t.size(); ++i) l += (i ? " " : "") + (i == 2 ? std::string("1O.0") : std::string(t[i]));
    replaceInFile(f, 3, l);
    CHECK_THROWS_WITH(runVigorSplit(excerptOptions(root, "out")),
                      "vigor: " + where + "field 3 (r): expected a finite number, got '1O.0'");
  }
  SECTION("satellite missing from satellite_list.txt") {
    const std::string sat = field(lines[3], 4);
    auto list = cvml::readLines(root / "splits/Chicago/satellite_list.txt", "t");
    list.erase(std::remove(list.begin(), list.end(), sat), list.end());
    std::ofstream(root / "splits/Chicago/satellite_list.txt") << [&] {
      std::string s;
      for (auto& x : list) s += x + "\n";
      return s;
    }();
    CHECK_THROWS_WITH(runVigorSplit(excerptOptions(root, "out")),
                      Catch::Contains(":4: satellite " + sat + " is not in "));
  }
  SECTION("a ../ path") {
    replaceInFile(f, 3, "../" + lines[3]);
    CHECK_THROWS_WITH(
        runVigorSplit(excerptOptions(root, "out")),
        Catch::StartsWith("vigor: " + where + "'../") && Catch::EndsWith("must be a plain file name (no path)"));
  }
  SECTION("a missing city") {
    fs::remove_all(root / "splits/Chicago");
    CHECK_THROWS_WITH(runVigorSplit(excerptOptions(root, "out")),
                      "split: city Chicago: folder " + (root / "splits/Chicago").string() + " not found");
  }
  SECTION("an unknown city") {
    auto o = excerptOptions(root, "out");
    o.cities = {"Paris"};
    CHECK_THROWS_WITH(runVigorSplit(o), Catch::StartsWith("split: unknown city 'Paris'"));
  }
  SECTION("a positive outside the central area") {
    auto t = cvml::splitWhitespace(lines[3]);
    std::string l;
    for (std::size_t i = 0; i < t.size(); ++i)
      l += (i ? " " : "") + (i == 2 ? std::string("200.0") : std::string(t[i]));
    replaceInFile(f, 3, l);
    CHECK_THROWS_WITH(runVigorSplit(excerptOptions(root, "out")), Catch::StartsWith("split: " + where + "positive ") &&
                                                                      Catch::Contains("outside the central area"));
    auto lenient = excerptOptions(root, "lenient_out");
    lenient.lenient = true;
    const auto r = runVigorSplit(lenient);
    CHECK(r.warnings == 2);  // outside the area, and disagreeing with the names
    CHECK(r.manifest["warnings"].size() == 2);
  }
  SECTION("an offset disagreeing with the names") {
    auto t = cvml::splitWhitespace(lines[3]);
    std::string l;
    const double c = cvml::parseDouble(t[9], "t", "c") + 12;
    for (std::size_t i = 0; i < t.size(); ++i)
      l += (i ? " " : "") + (i == 9 ? cvml::formatDouble(c) : std::string(t[i]));
    replaceInFile(f, 3, l);
    CHECK_THROWS_WITH(runVigorSplit(excerptOptions(root, "out")),
                      Catch::Contains(":4: offset of ") && Catch::Contains("disagrees with the names"));
  }
  SECTION("missing images with --check-images") {
    auto o = excerptOptions(root, "out");
    o.check_images = true;
    CHECK_THROWS_WITH(runVigorSplit(o), Catch::Contains("panorama") && Catch::Contains("not found"));
  }
  CHECK_FALSE(fs::exists("out"));
}

TEST_CASE("verify detects a single changed byte in any input or output", "[vigor_split]") {
  const auto root = copyExcerpt();
  runVigorSplit(excerptOptions(root, "out"));
  CHECK(verifySplit("out/manifest.json").differences.empty());
  const auto flip = [](const fs::path& p, std::size_t at) {
    std::string s = cvml::readFile(p, "t");
    s[at % s.size()] ^= 0x01;
    std::ofstream(p, std::ios::binary | std::ios::trunc) << s;
  };
  std::vector<fs::path> files = {"out/same_area/val.txt", "out/tuning/train.samples.csv",
                                 root / "splits/Seattle/same_area_balanced_test__corrected.txt",
                                 root / "splits/NewYork/satellite_list.txt"};
  for (const auto& p : files) {
    INFO(p.string());
    const std::string original = cvml::readFile(p, "t");
    flip(p, 1234);
    const auto report = verifySplit("out/manifest.json");
    CHECK_FALSE(report.differences.empty());
    std::ofstream(p, std::ios::binary | std::ios::trunc) << original;
  }
  CHECK(verifySplit("out/manifest.json").differences.empty());
}

TEST_CASE("synthetic VIGOR tree: every setting with consistent counts", "[vigor_split][synth]") {
  const fs::path root = cvml::test::synthSmall() / "vigor";
  VigorSplitOptions o;
  o.root = root;
  o.output = "out";
  o.check_images = true;
  o.samples = SampleKinds::kAll;
  const auto r = runVigorSplit(o);
  const auto& c = r.manifest["counts"];
  REQUIRE(c.contains("same_area"));
  REQUIRE(c.contains("cross_area"));
  REQUIRE(c.contains("tuning"));
  std::size_t same_train = 0, same_test = 0, ny_train = 0;
  std::size_t all[4] = {0, 0, 0, 0};
  int k = 0;
  for (const auto& city : cvml::data::vigorCities()) {
    const auto tr =
        cvml::data::readVigorSplitFile(root / "splits" / city.name / "same_area_balanced_train__corrected.txt");
    const auto te =
        cvml::data::readVigorSplitFile(root / "splits" / city.name / "same_area_balanced_test__corrected.txt");
    same_train += tr.size();
    same_test += te.size();
    if (std::string(city.name) == "NewYork") ny_train = tr.size();
    all[k++] =
        cvml::data::readVigorSplitFile(root / "splits" / city.name / "pano_label_balanced__corrected.txt").size();
  }
  const auto ceil20 = [](std::size_t n) { return static_cast<std::size_t>(std::ceil(0.2 * n)); };
  CHECK(c["same_area"]["val"]["total"] == ceil20(same_train));
  CHECK(c["same_area"]["train"]["total"] == same_train - ceil20(same_train));
  CHECK(c["same_area"]["test"]["total"] == same_test);
  const std::size_t cross_train = all[0] + all[1];  // New York + Seattle
  CHECK(c["cross_area"]["val"]["total"] == ceil20(cross_train));
  CHECK(c["cross_area"]["train"]["total"] == cross_train - ceil20(cross_train));
  CHECK(c["cross_area"]["test"]["total"] == all[2] + all[3]);
  CHECK(c["cross_area"]["test"].contains("Chicago"));
  CHECK_FALSE(c["cross_area"]["train"].contains("Chicago"));
  CHECK(c["tuning"]["val"]["total"] == ceil20(ny_train));
  // samples.csv lists positives and semi-positives.
  const auto samples = cvml::readLines("out/same_area/test.samples.csv", "t");
  CHECK(samples.size() == 1 + 4 * same_test);
  CHECK(r.warnings == 0);
}

TEST_CASE("synthetic VIGOR tree: a planted duplicate panorama across train and test is caught",
          "[vigor_split][synth]") {
  fs::create_directories("vigor");
  fs::copy(cvml::test::synthSmall() / "vigor/splits", "vigor/splits",
           fs::copy_options::recursive | fs::copy_options::create_hard_links);
  // Hard links would share edits with the cache: replace the one file we change by a copy.
  const fs::path train = "vigor/splits/Chicago/same_area_balanced_train__corrected.txt";
  const std::string text = cvml::readFile(train, "t");
  fs::remove(train);
  const auto test_lines = cvml::readLines("vigor/splits/Chicago/same_area_balanced_test__corrected.txt", "t");
  std::ofstream(train) << text << test_lines[2] << "\n";
  VigorSplitOptions o;
  o.root = "vigor";
  o.output = "out";
  CHECK_THROWS_WITH(runVigorSplit(o),
                    Catch::Contains("same_area: panorama " + field(test_lines[2], 0) + " is in both"));
  CHECK_FALSE(fs::exists("out"));
}

TEST_CASE("verify: a manifest with a missing key or a wrong type is one error naming the file", "[vigor_split]") {
  // Found by the manifest fuzz target (tests/fuzz/corpus/manifest/regression_missing_samples.json):
  // nlohmann's "[json.exception.out_of_range.403] key 'samples' not found" escaped as is.
  const auto root = copyExcerpt();
  runVigorSplit(excerptOptions(root, "out"));
  auto m = nlohmann::json::parse(cvml::readFile("out/manifest.json", "t"));
  const auto write = [](const std::string& name, const nlohmann::json& j) { std::ofstream(name) << j.dump(2); };
  auto no_samples = m;
  no_samples["options"].erase("samples");
  write("out/missing.json", no_samples);
  CHECK_THROWS_WITH(verifySplit("out/missing.json"),
                    Catch::StartsWith("split: out/missing.json: not a cvml-split VIGOR manifest: ") &&
                        Catch::Contains("key 'samples' not found"));
  auto wrong_type = m;
  wrong_type["tool"] = 3;
  write("out/wrong.json", wrong_type);
  CHECK_THROWS_WITH(verifySplit("out/wrong.json"),
                    Catch::StartsWith("split: out/wrong.json: not a cvml-split VIGOR manifest"));
  // A setting's name outside its table was read as the default ("corrected", "own", "positives")
  // and the regeneration compared against the wrong split: now it is an error naming the key.
  auto unknown = m;
  unknown["options"]["compat"] = "sklearn";
  write("out/unknown.json", unknown);
  CHECK_THROWS_WITH(verifySplit("out/unknown.json"),
                    "split: out/unknown.json: options.compat 'sklearn' is not own or seed");
  // A manifest of 0.1.0 (before the common report layout) kept the options under "settings".
  auto legacy = m;
  legacy["settings"] = legacy["options"];
  legacy.erase("options");
  write("out/legacy.json", legacy);
  CHECK(verifySplit("out/legacy.json").differences.empty());
  legacy["settings"]["compat"] = "sklearn";
  write("out/legacy.json", legacy);
  CHECK_THROWS_WITH(verifySplit("out/legacy.json"),
                    "split: out/legacy.json: settings.compat 'sklearn' is not own or seed");
  write("out/array.json", nlohmann::json::array({1, 2}));
  CHECK_THROWS_WITH(verifySplit("out/array.json"),
                    "split: out/array.json: not a cvml-split VIGOR manifest (not a JSON object)");
  // Nothing of the regeneration is left behind in the temporary folder.
  for (const auto& e : fs::directory_iterator(fs::temp_directory_path()))
    CHECK(e.path().filename().string().find("cvml-split-verify-" + std::to_string(::getpid())) == std::string::npos);
}
