#include "test_support.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "cvml/common/report.hpp"
#include "cvml/common/text.hpp"

namespace cvml::test {

CommandResult runCommand(const std::string& command_line) {
  static std::atomic<unsigned> counter{0};
  const std::string tag = std::to_string(counter++);
  const std::string out_file = ".cmd-out-" + tag, err_file = ".cmd-err-" + tag;
  const std::string full = "(" + command_line + ") >" + out_file + " 2>" + err_file + " </dev/null";
  const int status = std::system(full.c_str());
  CommandResult r;
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  auto slurp = [](const std::string& f) {
    std::ifstream in(f);
    std::stringstream ss;
    ss << in.rdbuf();
    std::remove(f.c_str());
    return ss.str();
  };
  r.out = slurp(out_file);
  r.err = slurp(err_file);
  return r;
}

const std::filesystem::path& synthSmall() {
  static const std::filesystem::path dir = [] {
    const std::filesystem::path cache = std::filesystem::path(CVML_TEST_CACHE_DIR);
    std::filesystem::create_directories(cache);
    const std::filesystem::path target = cache / "synth-small-seed1";
    const int fd = ::open((cache / "synth.lock").c_str(), O_CREAT | O_RDWR, 0644);
    ::flock(fd, LOCK_EX);
    // Keyed on the cvml-synth binary (size + mtime): a rebuilt generator regenerates the tree.
    // CVML_TEST_SYNTH_TOOL names another cvml-synth to make it (the sanitizer run in .ci/run uses
    // the normal build's: the tree's bytes are the same, pinned by tools/pinned, in a fraction of
    // an instrumented generator's time).
    const char* synth_override = std::getenv("CVML_TEST_SYNTH_TOOL");
    const std::filesystem::path tool =
        synth_override && *synth_override ? std::filesystem::path(synth_override) : toolsDir() / "cvml-synth";
    const std::string stamp = std::to_string(std::filesystem::file_size(tool)) + " " +
                              std::to_string(std::filesystem::last_write_time(tool).time_since_epoch().count());
    const std::filesystem::path stamp_file = cache / "synth-small-seed1.stamp";
    std::string old_stamp;
    if (std::ifstream in(stamp_file); in) std::getline(in, old_stamp);
    if (!std::filesystem::exists(target / "manifest.json") || old_stamp != stamp) {
      std::filesystem::remove_all(target);
      const auto r = runCommand(tool.string() + " -o " + target.string() + " --seed 1 --threads 2 --quiet");
      if (r.exit_code != 0) {
        ::close(fd);
        throw std::runtime_error("cvml-synth failed: " + r.err);
      }
      std::ofstream(stamp_file) << stamp << "\n";
    }
    ::flock(fd, LOCK_UN);
    ::close(fd);
    return target;
  }();
  return dir;
}

std::filesystem::path debianFile(const std::string& package, const std::string& path_suffix) {
  namespace fs = std::filesystem;
  const fs::path root = fs::path(CVML_TEST_CACHE_DIR) / "debian" / package;
  if (!fs::is_directory(root)) {
    // Fetched beside the target and renamed into place: test processes running at once never see
    // a half-extracted package.
    const fs::path tmp = root.string() + ".tmp-" + std::to_string(::getpid());
    fs::create_directories(tmp);
    const auto r =
        runCommand("cd '" + tmp.string() + "' && apt-get download " + package + " >/dev/null 2>&1 && dpkg-deb -x " +
                   package + "_*.deb x 2>&1 && rm -f " + package + "_*.deb");
    std::error_code ec;
    if (r.exit_code == 0) fs::rename(tmp, root, ec);
    fs::remove_all(tmp, ec);
    if (!fs::is_directory(root)) skip("Debian package " + package + " could not be downloaded (apt-get download)");
  }
  for (const auto& e : fs::recursive_directory_iterator(root)) {
    const std::string s = e.path().generic_string();
    if (s.size() >= path_suffix.size() &&
        s.compare(s.size() - path_suffix.size(), path_suffix.size(), path_suffix) == 0)
      return e.path();
  }
  skip("Debian package " + package + " has no file " + path_suffix);
}

std::string bytesDiffer(const std::vector<std::uint8_t>& a, const std::vector<std::uint8_t>& b) {
  if (a.size() != b.size()) return "sizes differ: " + std::to_string(a.size()) + " vs " + std::to_string(b.size());
  std::size_t n = 0, first = a.size();
  for (std::size_t i = 0; i < a.size(); ++i)
    if (a[i] != b[i]) {
      if (n++ == 0) first = i;
    }
  if (n == 0) return "";
  return std::to_string(n) + " of " + std::to_string(a.size()) + " bytes differ, the first at " +
         std::to_string(first) + " (" + std::to_string(a[first]) + " vs " + std::to_string(b[first]) + ")";
}

[[noreturn]] void skip(const std::string& reason) {
  const char* ci = std::getenv("CI");
  if (ci && std::string(ci) == "true") {
    std::fprintf(stderr, "FAILED (CI=true, where every input must exist): %s\n", reason.c_str());
    std::fflush(nullptr);
    std::_Exit(1);
  }
  std::fprintf(stderr, "SKIPPED: %s\n", reason.c_str());
  std::fflush(nullptr);
  // The test's own temporary folder (the current directory) goes, as after a finished test.
  std::error_code ec;
  const std::filesystem::path here = std::filesystem::current_path(ec);
  if (!ec && here.filename().string().rfind("cvml-test-", 0) == 0) {
    std::filesystem::current_path(here.parent_path(), ec);
    std::filesystem::remove_all(here, ec);
  }
  std::_Exit(77);
}

void requireSharedData() {
  if (!haveSharedData()) skip(sharedDataDir().string() + " (the seed's real files) is absent");
}

void writeTextFile(const std::filesystem::path& path, const std::string& content) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f << content;
  if (!f.flush()) throw std::runtime_error("test: cannot write " + path.string());
}

std::string reproducibleReport(const std::filesystem::path& report_json) {
  return withoutTimings(nlohmann::json::parse(readFile(report_json, "test"))).dump(2);
}

}  // namespace cvml::test
