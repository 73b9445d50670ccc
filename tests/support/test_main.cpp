// Catch2 main for every cvml test executable, plus a listener that runs each test case in a
// fresh temporary directory (the current directory while it runs), removed afterwards unless
// CVML_KEEP_TEST_DIRS is set.
#define CATCH_CONFIG_MAIN
#include <unistd.h>

#include <atomic>
#include <catch2/catch.hpp>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>

namespace fs = std::filesystem;

namespace {
class TempDirListener : public Catch::TestEventListenerBase {
 public:
  using TestEventListenerBase::TestEventListenerBase;

  void testCaseStarting(const Catch::TestCaseInfo& info) override {
    original_ = fs::current_path();
    static std::atomic<unsigned> counter{0};
    std::string safe;
    for (char c : info.name) safe.push_back(std::isalnum(static_cast<unsigned char>(c)) ? c : '_');
    safe = safe.substr(0, 60);
    dir_ = fs::temp_directory_path() /
           ("cvml-test-" + std::to_string(::getpid()) + "-" + std::to_string(counter++) + "-" + safe);
    fs::create_directories(dir_);
    fs::current_path(dir_);
  }

  void testCaseEnded(const Catch::TestCaseStats&) override {
    fs::current_path(original_);
    if (!std::getenv("CVML_KEEP_TEST_DIRS")) {
      std::error_code ec;
      fs::remove_all(dir_, ec);
    }
  }

 private:
  fs::path original_;
  fs::path dir_;
};
}  // namespace

CATCH_REGISTER_LISTENER(TempDirListener)
