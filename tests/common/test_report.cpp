// The common report layout (cvml/common/report.hpp): keys, hashes against known digests, the
// UTF-8 policies, and the reproducible part (everything but timings).
#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <thread>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/report.hpp"
#include "cvml/common/text.hpp"
#include "cvml/common/version.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {
// FIPS 180-2's examples.
constexpr const char* kShaAbc = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
constexpr const char* kShaEmpty = "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855";

void writeText(const fs::path& p, const std::string& text) {
  std::ofstream(p, std::ios::binary) << text;
}
}  // namespace

TEST_CASE("report: the common keys, file hashes and sizes, tool keys beside them", "[report]") {
  writeText("abc.txt", "abc");
  writeText("empty.txt", "");
  cvml::RunReport r("cvml-test");
  r.addInput("in/abc.txt", "abc.txt", {{"rows", 1}});
  r.options() = {{"seed", 7}};
  r.addOutputBytes("out.txt", "abc");
  r.addOutput("empty", "empty.txt");
  r["counts"] = {{"n", 3}};
  const json j = r.toJson();
  CHECK(j["tool"] == "cvml-test");
  CHECK(j["version"] == CVML_EXPECTED_VERSION);
  CHECK(std::string(cvml::kVersion) == CVML_EXPECTED_VERSION);
  REQUIRE(j["inputs"].size() == 1);
  CHECK(j["inputs"][0] == json({{"path", "in/abc.txt"}, {"sha256", kShaAbc}, {"bytes", 3}, {"rows", 1}}));
  CHECK(j["options"] == json({{"seed", 7}}));
  REQUIRE(j["outputs"].size() == 2);
  CHECK(j["outputs"][0] == json({{"path", "out.txt"}, {"sha256", kShaAbc}, {"bytes", 3}}));
  CHECK(j["outputs"][1] == json({{"path", "empty"}, {"sha256", kShaEmpty}, {"bytes", 0}}));
  CHECK(j["counts"]["n"] == 3);
  // Exactly the six common keys and the tool's own.
  CHECK(j.size() == 7);
  // A common key is set through its member only.
  for (const char* k : {"tool", "version", "inputs", "options", "outputs", "timings"})
    CHECK_THROWS_AS(r[k], std::logic_error);
  // A missing input is an error naming it.
  CHECK_THROWS_WITH(r.addInput("x", "missing.txt"), Catch::Contains("missing.txt"));
}

TEST_CASE("report: inputs hashed on several threads keep the given order", "[report]") {
  std::vector<cvml::RunReport::File> files;
  for (int i = 0; i < 40; ++i) {
    writeText("f" + std::to_string(i), std::string(static_cast<std::size_t>(i), 'x'));
    files.push_back({"f" + std::to_string(i), "f" + std::to_string(i), {{"i", i}}});
  }
  cvml::RunReport a("t"), b("t");
  a.addInputs(files, 4);
  for (const auto& f : files) b.addInput(f.path, f.file, f.extra);
  CHECK(a.toJson()["inputs"] == b.toJson()["inputs"]);
  CHECK(a.toJson()["inputs"][39]["bytes"] == 39);
  // Outputs by the same rule, counted by a progress.
  cvml::Progress progress("hash", files.size(), cvml::ProgressMode::kOff);
  a.addOutputs(files, 4, &progress);
  CHECK(a.toJson()["outputs"] == b.toJson()["inputs"]);
  CHECK(progress.done() == files.size());
  files.push_back({"gone", "gone.txt", json::object()});
  CHECK_THROWS_WITH(a.addInputs(files, 4), Catch::Contains("gone.txt"));
}

TEST_CASE("report: timings are seconds since the start, total last, and withoutTimings is reproducible", "[report]") {
  cvml::RunReport a("t"), b("t");
  a.options() = b.options() = {{"k", "v"}};
  a.phase("first");
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  a.phase("second");
  const json j = a.toJson();
  CHECK(j["timings"]["first"].get<double>() >= 0);
  CHECK(j["timings"]["second"].get<double>() >= j["timings"]["first"].get<double>() + 0.019);
  CHECK(j["timings"]["total"].get<double>() >= j["timings"]["second"].get<double>());
  CHECK(j != b.toJson());
  CHECK(cvml::withoutTimings(j) == cvml::withoutTimings(b.toJson()));
  CHECK_FALSE(cvml::withoutTimings(j).contains("timings"));
}

TEST_CASE("report: a name that is not UTF-8 is refused (strict, no file) or replaced", "[report]") {
  cvml::RunReport r("cvml-test");
  writeText("in.txt", "abc");
  r.addInput(std::string("sat/ny_\xa4.png"), "in.txt");
  try {
    r.write("strict.json", false, "split", cvml::ReportUtf8::kStrict);
    FAIL("no error");
  } catch (const cvml::Error& e) {
    CHECK(e.component() == "split");
    CHECK_THAT(e.message(), Catch::StartsWith("cvml-test report: a name or path is not valid UTF-8"));
  }
  CHECK_FALSE(fs::exists("strict.json"));
  r.write("replaced.json", false, "test", cvml::ReportUtf8::kReplace);
  const json j = json::parse(cvml::readFile("replaced.json", "t"));
  CHECK(j["inputs"][0]["path"] == "sat/ny_\xef\xbf\xbd.png");  // U+FFFD
  // The write is atomic and refuses to replace without overwrite.
  CHECK_THROWS_AS(r.write("replaced.json", false, "test", cvml::ReportUtf8::kReplace), cvml::Error);
  r.write("replaced.json", true, "test", cvml::ReportUtf8::kReplace);
}
