#include <catch2/catch.hpp>
#include <thread>
#include <vector>

#include "cvml/common/progress.hpp"

TEST_CASE("progress lines show count, percentage, rate and ETA", "[progress]") {
  CHECK(cvml::Progress::formatLine("stitch", 250, 1000, 10.0, false) == "stitch: 250/1000 (25%), 25.0/s, ETA 0:30");
  CHECK(cvml::Progress::formatLine("split", 7, 0, 2.0, false) == "split: 7, 3.5/s");
  const std::string bar = cvml::Progress::formatLine("sample", 500, 1000, 5.0, true);
  CHECK(bar == "sample [############............]  50%  500/1000  100/s  ETA 0:05");
  CHECK(cvml::Progress::formatLine("x", 1, 10, 0.0, false) == "x: 1/10 (10%), 0.0/s, ETA ?");
  CHECK(cvml::Progress::formatLine("x", 0, 100, 4000.0, false).find("ETA ?") != std::string::npos);
}

TEST_CASE("progress counting is thread-safe", "[progress]") {
  cvml::Progress p("count", 40000, cvml::ProgressMode::kOff);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&] {
      for (int i = 0; i < 10000; ++i) p.add();
    });
  for (auto& t : threads) t.join();
  CHECK(p.done() == 40000);
}
