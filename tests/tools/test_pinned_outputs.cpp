// Outputs pinned across versions: the bytes of cvml-synth's tree, cvml-stitch's mosaic, cvml-sample's
// manifests (which hold every patch's XXH3) and cvml-split's lists, against hashes written down from
// an earlier version (29b55a2, 2026-12-15; the same bytes as this one's; reports aside, whose layout
// changed in 0.2.0: their content is tested where each tool is). A refactor must leave them
// unchanged; a change meant to alter outputs updates
// the hash here and says why in its commit. (Debian 12's GDAL, libdeflate, libpng, OpenCV, x86-64
// without -march: the bytes are those of any such machine.)
#include <algorithm>
#include <catch2/catch.hpp>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cvml/common/hash.hpp"
#include "cvml/common/text.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using cvml::test::runCommand;

namespace {
std::string tool(const char* name) {
  return (cvml::test::toolsDir() / name).string();
}
std::string sha(const fs::path& p) {
  return cvml::sha256HexOfFile(p, "test");
}
}  // namespace

TEST_CASE("pinned: cvml-synth, cvml-stitch, cvml-sample and cvml-split write the bytes they wrote before", "[pinned]") {
  const fs::path synth = cvml::test::synthSmall();  // cvml-synth --seed 1 --threads 2 (--size small)
  // manifest.json's outputs list the sha256 of every file of the tree: one hash of them, as sorted
  // `sha256sum` lines, pins them all (the same 947 files and hashes as 29b55a2's manifest held in
  // its "sha256" object, before the common report layout).
  {
    const auto manifest = nlohmann::json::parse(cvml::readFile(synth / "manifest.json", "test"));
    std::vector<std::string> lines;
    for (const auto& o : manifest.at("outputs"))
      lines.push_back(o.at("sha256").get<std::string>() + "  " + o.at("path").get<std::string>() + "\n");
    std::sort(lines.begin(), lines.end(), [](const std::string& a, const std::string& b) {
      return a.substr(66) < b.substr(66);  // by path
    });
    std::string sums;
    for (const auto& l : lines) sums += l;
    CHECK(lines.size() == 947);
    CHECK(cvml::sha256Hex(sums) == "6bae33b90705efed8fa5b9030d52b5c26ebeb6e5a3f506489f98d764202cde2d");
  }

  // The seed-style tiles, feathered (the default) and registered, as the demo stitches them.
  REQUIRE(runCommand(tool("cvml-stitch") + " " + (synth / "tiles/utm-en").string() +
                     " --pattern utm-en --src-crs EPSG:32630 --zoom 20 -o m.tif --threads 2 --quiet")
              .exit_code == 0);
  CHECK(sha("m.tif") == "e651b9125950d4b4d2d8fe1ce0a905809ecafdfdaa3160655dac7d58bca240fb");
  REQUIRE(runCommand(
              tool("cvml-stitch") + " " + (synth / "tiles/utm-en").string() +
              " --pattern utm-en --src-crs EPSG:32630 --zoom 20 -o r.tif --register --blend last --threads 2 --quiet")
              .exit_code == 0);
  CHECK(sha("r.tif") == "615d84cf2b1b710d68505aa06c344abdb3f9eb4526ce57e2670412ca639287bf");

  REQUIRE(runCommand(tool("cvml-sample") + " --split robotcar --root " + (synth / "robotcar").string() + " --map " +
                     (synth / "world/satellite.tif").string() +
                     " --splits training,test1 --resize 128 --dry-run --threads 2 -o s --quiet")
              .exit_code == 0);
  CHECK(sha("s/training/manifest.csv") == "0b24aa8861b32e2e5acc3aa6fe560c898877b1f55b34c62454dbdac8056b10da");
  CHECK(sha("s/test1/manifest.csv") == "a4c73e2aecf4f1b77002399d174660e17b1f4b71302b6476e014d56e27f4723c");

  std::vector<std::string> dates;
  for (const auto& e : fs::directory_iterator(synth / "robotcar/traversals")) dates.push_back(e.path().stem().string());
  std::sort(dates.begin(), dates.end());
  REQUIRE(dates.size() >= 3);
  REQUIRE(runCommand(tool("cvml-split") + " robotcar --traversals " + (synth / "robotcar/traversals").string() +
                     " --role " + dates[0] + "=training --role " + dates[1] + "=validation --role " + dates[2] +
                     "=test -o rc --quiet")
              .exit_code == 0);
  CHECK(sha("rc/training.txt") == "b92f4cd81f119d8b7aba0b800a7f469b4b31872956ae81e1fe56f405be02211b");
  CHECK(sha("rc/lookup_test.txt") == "24f383975d7a37a7e48d40c05fabac792908b695c47c151f06de1771069cdefc");
  REQUIRE(
      runCommand(tool("cvml-split") + " vigor --root " + (synth / "vigor").string() + " --samples all -o vs --quiet")
          .exit_code == 0);
  CHECK(sha("vs/same_area/train.txt") == "57fbb09548b41ab47e5489304f0bb5afe55dcee21a7863569b45e17031bdc5cf");
  CHECK(sha("vs/same_area/train.samples.csv") == "2229d03cc0d612e1f57f5a1b901d2c1608515f00fe665c2c31b3404619e8c89b");
}
