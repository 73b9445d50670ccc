// README's first command: demo.sh's whole pipeline at its smallest size (--size tiny), its reuse
// of unchanged stages, and a kill in the middle of training followed by a run that resumes.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <filesystem>
#include <map>
#include <thread>

#include "cvml/common/csv.hpp"
#include "cvml/common/text.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml;

namespace {

fs::path repo() {
  return fs::path(CVML_TEST_DATA_DIR).parent_path().parent_path();
}

std::string demo(const fs::path& out, const std::string& extra = "") {
  return "CVML_BIN='" + test::toolsDir().string() + "' bash '" + (repo() / "demo.sh").string() +
         "' --size tiny --out '" + fs::absolute(out).string() + "' " + extra;
}

// split|method|metric -> value of the "positives" rows.
std::map<std::string, std::string> positives(const fs::path& metrics_csv) {
  std::map<std::string, std::string> v;
  for (const auto& l : readLines(metrics_csv, "test")) {
    const auto f = cvml::parseCsvRecord(l, "test", "csv");
    if (f.size() == 5 && f[1] == "positives") v[f[0] + "|" + f[2] + "|" + f[3]] = f[4];
  }
  return v;
}

}  // namespace

TEST_CASE("demo: the tiny pipeline runs end to end, reuses its stages and resumes after a kill", "[demo]") {
  if (!fs::exists(test::toolsDir() / "cvml-train") || !fs::exists(test::toolsDir() / "cvml-eval"))
    test::skip("demo: cvml-train / cvml-eval are not built (CVML_BUILD_TRAIN=OFF)");
  const fs::path out = "demo";
  auto r = test::runCommand(demo(out));
  INFO(r.out + r.err);
  REQUIRE(r.exit_code == 0);
  for (const char* p : {"synth/manifest.json", "oxford.tif", "patches/test1/manifest.csv", "vigor_splits/manifest.json",
                        "robotcar_lists", "run/last_weights.pt", "run_cvr/last_weights.pt", "report/report.md",
                        "report/metrics.csv", "report/per_sample.csv", "report/figures/errors_test1.png"})
    CHECK(fs::exists(out / p));
  // The printed summary is metrics.csv's: the means over the three test traversals.
  const auto v = positives(out / "report/metrics.csv");
  for (const char* m : {"ours", "cvr", "centre"}) {
    CHECK_THAT(r.out, Catch::Contains(v.at(std::string("splits|") + m + "|median_m_mean")));
    CHECK_THAT(r.out, Catch::Contains(v.at(std::string("splits|") + m + "|mean_m_mean")));
  }
  CHECK_THAT(r.out,
             Catch::Contains("ours is closer than centre-only on " + v.at("test1|ours|wins_vs_centre") + " of "));
  CHECK_THAT(r.out, Catch::Contains("re-run alone: "));
  for (const char* split : {"test1", "test2", "test3"}) CHECK(v.at(std::string(split) + "|ours|samples") == "16");
  std::size_t geotiffs = 0;
  for (const auto& e : fs::directory_iterator(out / "report/geotiff")) geotiffs += e.path().extension() == ".tif";
  CHECK(geotiffs == 9);  // best, median, worst of 3 traversals

  // Unchanged inputs: every stage is reused.
  r = test::runCommand(demo(out));
  REQUIRE(r.exit_code == 0);
  for (const char* s : {"synth", "stitch", "sample", "split-vigor", "split-robotcar", "train", "train-cvr", "eval"})
    CHECK_THAT(r.out, Catch::Contains(std::string("== ") + s + ": reused"));
  CHECK(positives(out / "report/metrics.csv") == v);

  // A changed input re-runs what depends on it: a different training config re-trains and re-evaluates.
  // Here: the train stage is forced (its key removed), killed once its first checkpoint exists,
  // and the next run resumes it from that checkpoint.
  fs::remove(out / ".stages/train.key");
  const pid_t pid = ::fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    ::setpgid(0, 0);
    const std::string cmd = demo(out) + " >demo-killed.log 2>&1";
    ::execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  ::setpgid(pid, pid);
  // The first run wrote run/checkpoint.pt long ago: wait for the new run's step-4 checkpoint.
  const auto t0 = std::chrono::steady_clock::now();
  bool seen = false;
  while (std::chrono::steady_clock::now() - t0 < std::chrono::seconds(120)) {
    if (fs::exists(out / ".stages/train.started") && fs::exists(out / "run/checkpoint.pt") &&
        !fs::exists(out / "run/last_weights.pt")) {
      seen = true;
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  REQUIRE(seen);
  ::kill(-pid, SIGKILL);
  int status = 0;
  ::waitpid(pid, &status, 0);
  CHECK(WIFSIGNALED(status));
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // the killed group's last children exit
  r = test::runCommand(demo(out));
  INFO(r.out + r.err);
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("== synth: reused") && Catch::Contains("== split-vigor: reused"));
  CHECK_THAT(r.out, Catch::Contains("resuming the interrupted run from its checkpoint"));
  CHECK_THAT(r.out, Catch::Contains("== train-cvr: reused"));
  // The resumed run has every step once, as many as the uninterrupted one had.
  const auto epochs = readLines(out / "run/metrics_epochs.csv", "test");
  REQUIRE(epochs.size() == 3);  // header + 2 epochs
  const std::string total = cvml::parseCsvRecord(epochs.back(), "test", "csv").at(1);
  const auto steps = readLines(out / "run/metrics_steps.csv", "test");
  CHECK(std::to_string(steps.size() - 1) == total);
  for (std::size_t i = 1; i < steps.size(); ++i)
    CHECK(cvml::parseCsvRecord(steps[i], "test", "csv").at(1) == std::to_string(i));
  CHECK(fs::exists(out / "report/report.md"));
  CHECK_FALSE(fs::exists(out / ".stages/train.started"));
}
