#include <catch2/catch.hpp>
#include <filesystem>
#include <sstream>

#include "cvml/splits/numpy_random.hpp"
#include "split_fixtures.hpp"
#include "test_support.hpp"

using namespace cvml::splits;

TEST_CASE("MT19937 legacy seeding matches NumPy's RandomState", "[numpy]") {
  // numpy.random.RandomState(42).permutation(10) == [8 1 5 0 7 2 9 4 3 6]
  CHECK(numpyPermutation(10, 42) == std::vector<std::size_t>{8, 1, 5, 0, 7, 2, 9, 4, 3, 6});
  // The reference mt19937ar.c output for init_genrand(5489) starts 3499211612, 581869302.
  NumpyLegacyMt19937 mt(5489);
  CHECK(mt.nextU32() == 3499211612u);
  CHECK(mt.nextU32() == 581869302u);
}

TEST_CASE("train_test_split matches the committed sklearn fixtures", "[numpy]") {
  for (std::size_t n : {7, 120, 360, 1000, 13885}) {
    INFO("n = " << n);
    const auto [test, train] =
        readSklearnFixture(cvml::test::dataDir() / ("splits/sklearn_split_" + std::to_string(n) + ".txt"));
    const TrainTestIndices got = sklearnTrainTestSplit(n, 0.2, 42);
    CHECK(got.test == test);
    CHECK(got.train == train);
  }
}

TEST_CASE("train_test_split matches live python3-sklearn for other sizes and seeds", "[numpy]") {
  if (!std::filesystem::exists("/usr/bin/python3")) cvml::test::skip("/usr/bin/python3 is absent");
  const auto probe = cvml::test::runCommand("/usr/bin/python3 -c 'import sklearn'");
  if (probe.exit_code != 0) cvml::test::skip("python3-sklearn is not installed (the committed fixtures still hold)");
  for (auto [n, seed] :
       std::vector<std::pair<std::size_t, std::uint32_t>>{{52609, 42}, {51520, 42}, {999, 7}, {2, 0}}) {
    INFO("n = " << n << " seed = " << seed);
    const auto r = cvml::test::runCommand(
        "/usr/bin/python3 -c \"from sklearn.model_selection import train_test_split as t; "
        "a,b=t(list(range(" +
        std::to_string(n) + ")),test_size=0.2,random_state=" + std::to_string(seed) +
        "); print(' '.join(map(str,b))); print(' '.join(map(str,a)))\"");
    REQUIRE(r.exit_code == 0);
    std::istringstream in(r.out);
    std::string test_line, train_line;
    std::getline(in, test_line);
    std::getline(in, train_line);
    const auto got = sklearnTrainTestSplit(n, 0.2, seed);
    std::string t, tr;
    for (auto i : got.test) t += (t.empty() ? "" : " ") + std::to_string(i);
    for (auto i : got.train) tr += (tr.empty() ? "" : " ") + std::to_string(i);
    CHECK(t == test_line);
    CHECK(tr == train_line);
  }
}
