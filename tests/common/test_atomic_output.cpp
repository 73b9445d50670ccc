#include <catch2/catch.hpp>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace fs = std::filesystem;

TEST_CASE("atomic file appears complete on commit", "[atomic]") {
  {
    cvml::AtomicFile f("out.txt", false, "test");
    f.write("hello ");
    CHECK_FALSE(fs::exists("out.txt"));
    f.write("world");
    f.commit();
  }
  CHECK(cvml::readFile("out.txt", "test") == "hello world");
  // Only the target is left in the folder.
  int entries = 0;
  for (auto& e : fs::directory_iterator(".")) entries += e.path().filename().string()[0] != '.' ||
                                                          e.path().filename().string().find("cvml-tmp") != std::string::npos;
  CHECK(entries == 1);
}

TEST_CASE("an exception before commit leaves nothing behind", "[atomic]") {
  try {
    cvml::AtomicFile f("out.bin", false, "test");
    f.write("partial");
    throw std::runtime_error("boom");
  } catch (const std::runtime_error&) {
  }
  CHECK(fs::is_empty("."));
}

TEST_CASE("refuses to overwrite without the flag, replaces with it", "[atomic]") {
  cvml::writeFileAtomic("x.txt", "one", false, "test");
  try {
    cvml::writeFileAtomic("x.txt", "two", false, "test");
    FAIL("expected an error");
  } catch (const cvml::Error& e) {
    CHECK(std::string(e.what()) == "test: output x.txt: already exists (use --overwrite to replace it)");
  }
  CHECK(cvml::readFile("x.txt", "test") == "one");
  cvml::writeFileAtomic("x.txt", "two", true, "test");
  CHECK(cvml::readFile("x.txt", "test") == "two");
}

TEST_CASE("checkOutputPath fails early on a missing or unwritable folder", "[atomic]") {
  CHECK_THROWS_WITH(cvml::checkOutputPath("no/such/dir/out.tif", false, "stitch"),
                    "stitch: output no/such/dir/out.tif: folder no/such/dir does not exist");
  fs::create_directory("folder");
  CHECK_THROWS_WITH(cvml::checkOutputPath("folder", true, "stitch"),
                    "stitch: output folder: is a folder");
  if (::geteuid() != 0) {  // root may write anywhere
    fs::create_directory("ro");
    fs::permissions("ro", fs::perms::owner_read | fs::perms::owner_exec);
    CHECK_THROWS(cvml::checkOutputPath("ro/x", false, "t"));
  }
}

TEST_CASE("a writer killed mid-way leaves no partial file at the target name", "[atomic]") {
  const pid_t child = ::fork();
  REQUIRE(child >= 0);
  if (child == 0) {
    // Child: write forever in chunks, never committing.
    try {
      cvml::AtomicFile f("big.dat", false, "test");
      const std::string chunk(1 << 16, 'x');
      for (;;) f.write(chunk);
    } catch (...) {
    }
    ::_exit(0);
  }
  // Wait until the temporary has real content, then kill the writer without warning.
  bool saw_temp = false;
  for (int i = 0; i < 500 && !saw_temp; ++i) {
    for (auto& e : fs::directory_iterator("."))
      if (e.path().filename().string().find("big.dat.cvml-tmp") != std::string::npos &&
          fs::file_size(e.path()) > (1 << 20))
        saw_temp = true;
    if (!saw_temp) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ::kill(child, SIGKILL);
  int status = 0;
  ::waitpid(child, &status, 0);
  CHECK(saw_temp);
  CHECK(WIFSIGNALED(status));
  CHECK_FALSE(fs::exists("big.dat"));
}
