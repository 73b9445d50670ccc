#pragma once
// Helpers shared by the tests. Each test case runs in its own fresh temporary directory (the
// current directory; see test_main.cpp), so relative paths are private to the test.

#include <cstdint>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <string>
#include <vector>

namespace cvml::test {

// tests/data in the source tree (committed fixtures).
inline std::filesystem::path dataDir() {
  return CVML_TEST_DATA_DIR;
}
// ../shared/data beside the checkout (real seed files; the environment variable
// CVML_SHARED_DATA_DIR points elsewhere); may be absent for users.
inline std::filesystem::path sharedDataDir() {
  const char* env = std::getenv("CVML_SHARED_DATA_DIR");
  return env && *env ? std::filesystem::path(env) : std::filesystem::path(CVML_SHARED_DATA_DIR);
}
inline bool haveSharedData() {
  return std::filesystem::is_directory(sharedDataDir());
}

// Ends the current test case as SKIPPED (the process exits with 77, ctest's SKIP_RETURN_CODE for
// every cvml test, so ctest lists it under "not run" with the reason printed) -- except under
// CI=true, where every input must be present and a missing one FAILS the test. Use it instead of
// returning early, which would pass with nothing checked.
[[noreturn]] void skip(const std::string& reason);
// skip() unless ../shared/data is present.
void requireSharedData();
// The build's tools folder (cvml-* executables).
inline std::filesystem::path toolsDir() {
  return CVML_TOOLS_DIR;
}

// A cvml-synth --size small tree (seed 1, all parts), made once per build by the cvml-synth tool
// under build/test-cache/ and shared by every test that only reads it (guarded by a file lock).
const std::filesystem::path& synthSmall();

struct CommandResult {
  int exit_code = -1;
  std::string out;  // stdout
  std::string err;  // stderr
};
// Runs a shell command line (sh -c), capturing stdout and stderr.
CommandResult runCommand(const std::string& command_line);

// A file shipped by a Debian package (e.g. "r-cran-terra", "terra/ex/elev.tif": the path ends
// with it), fetched once per build with apt-get download + dpkg-deb -x into build/test-cache/debian
// (a real-data source for tests, never a runtime dependency). skip()s when it cannot be fetched.
std::filesystem::path debianFile(const std::string& package, const std::string& path_suffix);

// Equality of two (large) byte buffers for CHECK(): "" when equal, else what differs (sizes, the
// count of differing bytes and the first one) -- Catch would otherwise print millions of values.
std::string bytesDiffer(const std::vector<std::uint8_t>& a, const std::vector<std::uint8_t>& b);

// `content` as the whole of the file `path` (binary, truncating).
void writeTextFile(const std::filesystem::path& path, const std::string& content);

// Writes `content` to `path`, calls read(path) and returns what() of the exception it throws, or
// "no error" when it returns: for tables of bad inputs and their one-line messages.
template <class Read>
std::string errorOf(const std::filesystem::path& path, const std::string& content, Read read) {
  writeTextFile(path, content);
  try {
    read(path);
  } catch (const std::exception& e) {
    return e.what();
  }
  return "no error";
}

// A tool's report (cvml/common/report.hpp) as text without its "timings": what two runs of the same
// job must agree on byte for byte.
std::string reproducibleReport(const std::filesystem::path& report_json);

}  // namespace cvml::test
