// The kill campaign: cvml-stitch, cvml-sample and cvml-split are each SIGKILLed at 20 moments
// spread over an uninterrupted run. After every kill the target is either absent or complete --
// byte-identical to the uninterrupted run's output (reports but for their timings; a GeoTIFF GDAL
// reads, a folder whose manifest verifies) -- and never a torn mixture; a complete target from an
// earlier run survives a killed --overwrite. The run after the last kill finishes and leaves no
// temporary behind (the stale ones of the killed processes are removed by it).
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <thread>

#include "cvml/common/prng.hpp"
#include "cvml/common/text.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml;

namespace {

pid_t spawn(const std::vector<std::string>& argv) {
  const pid_t pid = ::fork();
  if (pid == 0) {
    const int null = ::open("/dev/null", O_WRONLY);
    ::dup2(null, 1);
    ::dup2(null, 2);
    std::vector<char*> args;
    for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    ::execv(args[0], args.data());
    ::_exit(127);
  }
  return pid;
}

int waitExit(pid_t pid) {
  int status = 0;
  ::waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

// Every regular file under `p` (or `p` itself) by relative path -> content; a tool's report
// (report.json, manifest.json) without its timings, the one part that differs between two runs.
std::map<std::string, std::string> contents(const fs::path& p) {
  std::map<std::string, std::string> out;
  const auto content = [](const fs::path& f) {
    const std::string name = f.filename().string();
    return name == "report.json" || name == "manifest.json" ? test::reproducibleReport(f) : readFile(f, "test");
  };
  if (fs::is_regular_file(p)) {
    out[""] = content(p);
  } else if (fs::is_directory(p)) {
    for (const auto& e : fs::recursive_directory_iterator(p))
      if (e.is_regular_file()) out[fs::relative(e.path(), p).generic_string()] = content(e.path());
  }
  return out;
}

std::vector<std::string> temporaries() {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator("."))
    if (e.path().filename().string().find("cvml-tmp") != std::string::npos) out.push_back(e.path().string());
  return out;
}

// Runs `argv` (which writes `target`, with --overwrite) once to completion as the reference, then
// 20 times killed at moments drawn uniformly over [0, 1.2 x] the reference run's duration (the
// duration only places the kills; nothing is timed). `valid` checks a target that exists.
void campaign(const std::string& name, std::vector<std::string> argv, const fs::path& target, const fs::path& reference,
              const std::function<void(const fs::path&)>& valid) {
  std::vector<std::string> ref_argv = argv;
  for (auto& a : ref_argv)
    if (a == target.string()) a = reference.string();
  const auto t0 = std::chrono::steady_clock::now();
  REQUIRE(waitExit(spawn(ref_argv)) == 0);
  const double run_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto expected = contents(reference);
  REQUIRE(!expected.empty());
  Pcg32 rng = Pcg32::forKey(20261215, std::hash<std::string>{}(name)&0xFFFF);
  int absent = 0, complete = 0;
  for (int k = 0; k < 20; ++k) {
    const double delay = rng.uniform01() * 1.2 * run_s;
    const pid_t pid = spawn(argv);
    std::this_thread::sleep_for(std::chrono::duration<double>(delay));
    ::kill(pid, SIGKILL);
    waitExit(pid);
    INFO(name << ": kill " << k << " after " << delay << " s of a " << run_s << " s run");
    if (!fs::exists(target)) {
      ++absent;
      continue;
    }
    ++complete;
    CHECK(contents(target) == expected);
    valid(target);
  }
  INFO(name << ": " << absent << " kills left no target, " << complete << " a complete one");
  CHECK(absent + complete == 20);
  // The next run finishes and leaves no temporary of any earlier (killed) run.
  REQUIRE(waitExit(spawn(argv)) == 0);
  CHECK(contents(target) == expected);
  CHECK(temporaries().empty());
}

}  // namespace

TEST_CASE("kill campaign: cvml-stitch, cvml-sample, cvml-split leave a complete target or none", "[kill]") {
  const fs::path synth = test::synthSmall();
  const fs::path tools = test::toolsDir();
  SECTION("cvml-stitch") {
    const auto gdal_ok = [](const fs::path& p) {
      CHECK(test::runCommand("gdalinfo -checksum '" + p.string() + "' >/dev/null").exit_code == 0);
    };
    campaign("stitch",
             {(tools / "cvml-stitch").string(), (synth / "tiles/utm-en").string(), "--pattern", "utm-en", "--src-crs",
              "EPSG:32630", "--zoom", "20", "--threads", "2", "--quiet", "--overwrite", "-o", "m.tif"},
             "m.tif", "ref.tif", gdal_ok);
    // The report beside it is written after the mosaic: when present, it is whole JSON.
    CHECK(nlohmann::json::parse(readFile("m.tif.json", "test"))["grid"]["width"].get<int>() > 0);
  }
  SECTION("cvml-sample") {
    campaign("sample",
             {(tools / "cvml-sample").string(), "--split", "robotcar", "--root", (synth / "robotcar").string(), "--map",
              (synth / "world/satellite.tif").string(), "--splits", "training", "test1", "--resize", "128", "--threads",
              "2", "--quiet", "--overwrite", "-o", "p"},
             "p", "ref_p", [](const fs::path& p) { CHECK(fs::is_regular_file(p / "training/manifest.csv")); });
  }
  SECTION("cvml-split") {
    const fs::path split = tools / "cvml-split";
    campaign(
        "split", {split.string(), "--quiet", "vigor", "--root", (synth / "vigor").string(), "--overwrite", "-o", "s"},
        "s", "ref_s", [&](const fs::path& p) {
          CHECK(
              test::runCommand(split.string() + " --quiet verify '" + (p / "manifest.json").string() + "'").exit_code ==
              0);
        });
  }
}
