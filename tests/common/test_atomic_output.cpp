#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/temporaries.hpp"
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
  for (auto& e : fs::directory_iterator("."))
    entries +=
        e.path().filename().string()[0] != '.' || e.path().filename().string().find("cvml-tmp") != std::string::npos;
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
  CHECK_THROWS_WITH(cvml::checkOutputPath("folder", true, "stitch"), "stitch: output folder: is a folder");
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

namespace {
// A child that writes into an atomic file and an atomic folder forever; the parent kills it.
pid_t startWriter() {
  const pid_t child = ::fork();
  if (child == 0) {
    cvml::temporaries::installSignalCleanup();
    try {
      cvml::AtomicDirectory d("tree", false, "test");
      fs::create_directories(d.tempPath() / "a" / "b");
      for (int i = 0; i < 50; ++i) std::ofstream(d.tempPath() / "a" / "b" / std::to_string(i)) << i;
      std::ofstream(d.tempPath() / "top.txt") << "x";
      cvml::AtomicFile f("big.dat", false, "test");
      const std::string chunk(1 << 16, 'x');
      for (;;) f.write(chunk);
    } catch (...) {
    }
    ::_exit(0);
  }
  return child;
}

std::vector<std::string> temporariesHere() {
  std::vector<std::string> out;
  for (auto& e : fs::directory_iterator("."))
    if (e.path().filename().string().find(".cvml-") != std::string::npos) out.push_back(e.path().filename().string());
  return out;
}

bool waitForTemporaries() {
  for (int i = 0; i < 500; ++i) {
    for (auto& e : fs::directory_iterator("."))
      if (e.path().filename().string().find("big.dat.cvml-tmp") != std::string::npos &&
          fs::file_size(e.path()) > (1 << 20))
        return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return false;
}
}  // namespace

TEST_CASE("SIGINT and SIGTERM remove the temporaries of unfinished outputs", "[atomic]") {
  for (int sig : {SIGINT, SIGTERM}) {
    const pid_t child = startWriter();
    REQUIRE(child > 0);
    REQUIRE(waitForTemporaries());
    CHECK(temporariesHere().size() == 2);  // the folder and the file
    ::kill(child, sig);
    int status = 0;
    ::waitpid(child, &status, 0);
    CHECK(WIFSIGNALED(status));
    CHECK(WTERMSIG(status) == sig);  // it still dies by the signal
    INFO("signal " << sig);
    CHECK(temporariesHere().empty());
    CHECK_FALSE(fs::exists("big.dat"));
    CHECK_FALSE(fs::exists("tree"));
  }
}

TEST_CASE("after a SIGKILL the next output to the same name removes the stale temporaries", "[atomic]") {
  // The parent has its tag before it forks (as when an earlier output ran in this process): the
  // child's temporaries must still carry the child's own tag, or they pass for the live parent's.
  const std::string parent_tag = cvml::temporaries::processTag();
  const pid_t child = startWriter();
  REQUIRE(child > 0);
  REQUIRE(waitForTemporaries());
  ::kill(child, SIGKILL);
  int status = 0;
  ::waitpid(child, &status, 0);
  REQUIRE(temporariesHere().size() == 2);  // SIGKILL cannot be caught
  for (const std::string& t : temporariesHere())
    CHECK(t.find("-" + std::to_string(child) + "-") != std::string::npos);  // the child's pid
  CHECK(cvml::temporaries::processTag() == parent_tag);
  // A temporary of a LIVE process (this one, and a made-up one of pid 1 with its real start time)
  // is kept; one of pid 1 with another start time is the stale leftover of a reused pid.
  std::ofstream(".big.dat.cvml-tmp-" + cvml::temporaries::processTag() + "-99.dat") << "mine";
  CHECK(cvml::temporaries::ownerAlive(cvml::temporaries::processTag()));
  CHECK_FALSE(cvml::temporaries::ownerAlive("1-1"));
  CHECK_FALSE(cvml::temporaries::ownerAlive("999999999"));
  std::ofstream(".big.dat.cvml-tmp-1-1-0.dat") << "reused pid";
  {
    cvml::AtomicFile f("big.dat", false, "test");
    f.write("done");
    f.commit();
  }
  cvml::AtomicDirectory d("tree", false, "test");
  d.commit();
  const auto left = temporariesHere();
  REQUIRE(left.size() == 1);
  CHECK(left[0] == ".big.dat.cvml-tmp-" + cvml::temporaries::processTag() + "-99.dat");
  CHECK(cvml::readFile("big.dat", "test") == "done");
}

TEST_CASE("overwrite replaces only a regular file, and a marked folder only when it holds its marker", "[atomic]") {
  REQUIRE(::mkfifo("fifo", 0644) == 0);
  CHECK_THROWS_WITH(cvml::checkOutputPath("fifo", true, "stitch"),
                    "stitch: output fifo: is not a regular file (a device, FIFO or socket); refusing to replace it");
  CHECK_THROWS_WITH(
      cvml::checkOutputPath("/dev/null", true, "stitch"),
      "stitch: output /dev/null: is not a regular file (a device, FIFO or socket); refusing to replace it");
  std::ofstream("plain") << "x";
  CHECK_THROWS_WITH(cvml::checkOutputPath("plain/out.tif", true, "stitch"),
                    "stitch: output plain/out.tif: folder plain is not a folder");
  fs::create_directories("photos");
  std::ofstream("photos/holiday.jpg") << "precious";
  CHECK_THROWS_WITH(cvml::AtomicDirectory("photos", true, "split", "manifest.json"),
                    "split: output photos: exists and holds no manifest.json, so it is not an output of this tool; "
                    "refusing to replace it");
  CHECK(fs::exists("photos/holiday.jpg"));
  std::ofstream("photos/manifest.json") << "{}";
  cvml::AtomicDirectory ok("photos", true, "split", "manifest.json");
  ok.commit();
  CHECK_FALSE(fs::exists("photos/holiday.jpg"));
}
