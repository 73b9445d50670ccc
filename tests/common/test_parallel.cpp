// cvml::parallelFor / parallelForRanges: every index once, the caller's thread included, and the
// one error policy -- the first exception is rethrown on the caller's thread, the rest of the work
// is cancelled.
#include <algorithm>
#include <atomic>
#include <catch2/catch.hpp>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>
#include <vector>

#include "cvml/common/error.hpp"
#include "cvml/common/parallel.hpp"

using namespace cvml;

TEST_CASE("parallelFor runs every index exactly once on at most `threads` threads") {
  for (int threads : {1, 2, 3, 8}) {
    for (std::size_t n : {std::size_t{0}, std::size_t{1}, std::size_t{5}, std::size_t{1000}}) {
      std::vector<std::atomic<int>> hits(n);
      std::mutex m;
      std::set<std::thread::id> ids;
      std::set<int> workers;
      parallelFor(n, threads, [&](std::size_t i, int w) {
        ++hits[i];
        std::lock_guard<std::mutex> lock(m);
        ids.insert(std::this_thread::get_id());
        workers.insert(w);
      });
      INFO("threads " << threads << ", n " << n);
      for (std::size_t i = 0; i < n; ++i) CHECK(hits[i] == 1);
      CHECK(ids.size() <= static_cast<std::size_t>(parallelWorkers(n, threads)));
      for (int w : workers) CHECK((w >= 0 && w < parallelWorkers(n, threads)));
      if (threads == 1 && n > 0) CHECK(ids == std::set<std::thread::id>{std::this_thread::get_id()});
    }
  }
  CHECK(parallelWorkers(0, 4) == 1);
  CHECK(parallelWorkers(3, 8) == 3);
  CHECK(parallelWorkers(100, 0) == 1);
}

TEST_CASE("parallelFor: a throw in a worker reaches the caller with its type and message, and stops the loop") {
  // One thread: in order, so exactly the indices up to the failing one ran.
  std::atomic<std::size_t> ran{0};
  CHECK_THROWS_WITH(parallelFor(100, 1,
                                [&](std::size_t i) {
                                  ++ran;
                                  if (i == 10) throw Error("test", "index 10 failed");
                                }),
                    "test: index 10 failed");
  CHECK(ran == 11);
  // Several threads: the cvml::Error comes back as itself; the remaining indices are not started
  // (each worker checks for a failure before taking the next index).
  for (int threads : {2, 4}) {
    ran = 0;
    const std::size_t n = 1000000;
    try {
      parallelFor(n, threads, [&](std::size_t i) {
        ++ran;
        if (i == 100) throw Error("test", "index 100 failed");
      });
      FAIL("no exception");
    } catch (const Error& e) {
      CHECK(std::string(e.what()) == "test: index 100 failed");
    }
    INFO("threads " << threads << ": " << ran << " indices ran");
    CHECK(ran < n / 2);
  }
  // Other exception types pass through unchanged too (std::bad_alloc in a worker was std::terminate).
  CHECK_THROWS_AS(parallelFor(8, 4,
                              [](std::size_t i) {
                                if (i == 3) throw std::bad_alloc();
                              }),
                  std::bad_alloc);
  // When several indices fail, one of their errors is rethrown, never a mixture.
  try {
    parallelFor(64, 4, [](std::size_t i) { throw std::runtime_error("fail " + std::to_string(i)); });
  } catch (const std::runtime_error& e) {
    CHECK_THAT(e.what(), Catch::StartsWith("fail "));
  }
}

TEST_CASE("parallelForRanges cuts 0 .. n the same way for any thread count") {
  for (std::size_t n : {std::size_t{1}, std::size_t{7}, std::size_t{100}}) {
    for (std::size_t chunks : {std::size_t{1}, std::size_t{3}, std::size_t{8}, std::size_t{200}}) {
      std::vector<std::pair<std::size_t, std::size_t>> reference;
      for (int threads : {1, 2, 5}) {
        std::mutex m;
        std::vector<std::pair<std::size_t, std::size_t>> got;
        std::vector<int> cover(n, 0);
        parallelForRanges(n, chunks, threads, [&](std::size_t b, std::size_t e, int) {
          std::lock_guard<std::mutex> lock(m);
          got.emplace_back(b, e);
          for (std::size_t i = b; i < e; ++i) ++cover[i];
        });
        std::sort(got.begin(), got.end());
        for (int c : cover) CHECK(c == 1);
        if (reference.empty()) reference = got;
        CHECK(got == reference);
      }
    }
  }
}
