#include <algorithm>
#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>

#include "test_support.hpp"

namespace fs = std::filesystem;
using cvml::test::runCommand;

namespace {
std::string tool() {
  return (cvml::test::toolsDir() / "cvml-split").string();
}
std::string excerpt() {
  return (cvml::test::dataDir() / "vigor").string();
}
int lines(const std::string& s) {
  return static_cast<int>(std::count(s.begin(), s.end(), '\n'));
}
}  // namespace

TEST_CASE("cvml-split --help shows examples and exits 0", "[cvml-split]") {
  const auto r = runCommand(tool() + " --help");
  CHECK(r.exit_code == 0);
  CHECK(r.out.find("Examples:") != std::string::npos);
  CHECK(runCommand(tool() + " vigor --help").exit_code == 0);
}

TEST_CASE("cvml-split usage errors exit 2", "[cvml-split]") {
  CHECK(runCommand(tool()).exit_code == 2);
  const auto r = runCommand(tool() + " vigor -o out");
  CHECK(r.exit_code == 2);
  CHECK(r.err.find("--root is required") != std::string::npos);
  CHECK(runCommand(tool() + " vigor --root x -o y --compat nope").exit_code == 2);
}

TEST_CASE("cvml-split vigor end to end, verify, and refusal to overwrite", "[cvml-split]") {
  const std::string cmd = tool() + " vigor --root " + excerpt() + " --cities NewYork,Seattle,Chicago -o out --quiet";
  const auto r = runCommand(cmd);
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(fs::exists("out/same_area/val.txt"));
  const auto v = runCommand(tool() + " verify out/manifest.json");
  CHECK(v.exit_code == 0);
  CHECK(v.out.find("OK") == 0);
  const auto again = runCommand(cmd);
  CHECK(again.exit_code == 1);
  CHECK(lines(again.err) == 1);
  CHECK(again.err == "cvml-split: split: output out: already exists (use --overwrite to replace it)\n");
  CHECK(runCommand(cmd + " --overwrite").exit_code == 0);
}

TEST_CASE("cvml-split bad input: exit 1, one line, no output left", "[cvml-split]") {
  fs::copy(cvml::test::dataDir() / "vigor", "v", fs::copy_options::recursive);
  { std::ofstream("v/splits/Seattle/same_area_balanced_test__corrected.txt", std::ios::app) << "a b c\n"; }
  const auto r = runCommand(tool() + " vigor --root v --cities Seattle -o out");
  CHECK(r.exit_code == 1);
  CHECK(lines(r.err) == 1);
  CHECK(r.err.find("v/splits/Seattle/same_area_balanced_test__corrected.txt:121: expected 13 fields") !=
        std::string::npos);
  CHECK_FALSE(fs::exists("out"));
  // Only the copied input is in the folder: no temporary was left behind.
  int entries = 0;
  for (auto& e : fs::directory_iterator(".")) entries += e.path().filename() != "v";
  CHECK(entries == 0);
  const auto bad_out = runCommand(tool() + " vigor --root v --cities Seattle -o no/such/dir");
  CHECK(bad_out.exit_code == 1);
  CHECK(bad_out.err == "cvml-split: split: output no/such/dir: folder no/such does not exist\n");
}
