#include <catch2/catch.hpp>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <vector>

#include "cvml/common/prng.hpp"

using cvml::Pcg32;
using cvml::SplitMix64;

TEST_CASE("SplitMix64 matches the published reference outputs", "[prng]") {
  // Vigna's splitmix64.c; seed 1234567 values as on Rosetta Code "Pseudo-random numbers/Splitmix64".
  SplitMix64 a(1234567);
  const std::uint64_t expected[] = {6457827717110365317ULL, 3203168211198807973ULL, 9817491932198370423ULL,
                                    4593380528125082431ULL, 16408922859458223821ULL};
  for (auto e : expected) CHECK(a.next() == e);
  SplitMix64 z(0);
  CHECK(z.next() == 0xe220a8397b1dcdafULL);
  CHECK(z.next() == 0x6e789e6aa1b965f4ULL);
  CHECK(z.next() == 0x06c45d188009454fULL);
}

TEST_CASE("Pcg32 matches pcg32-demo of the reference pcg-c-basic", "[prng]") {
  // pcg32-demo.c: pcg32_srandom_r(&rng, 42u, 54u), then six pcg32_random_r calls.
  Pcg32 rng(42, 54);
  const std::uint32_t expected[] = {0xa15c02b7u, 0x7b47f409u, 0xba1d3330u, 0x83d2f293u, 0xbfa4784bu, 0xcbed606eu};
  for (auto e : expected) CHECK(rng.nextU32() == e);
}

TEST_CASE("the same seed gives the same first million outputs", "[prng]") {
  Pcg32 a(20221012, 7), b(20221012, 7), c(20221013, 7);
  std::uint64_t diff_c = 0;
  for (int i = 0; i < 1000000; ++i) {
    const auto x = a.nextU32();
    REQUIRE(x == b.nextU32());
    diff_c += (x != c.nextU32());
  }
  CHECK(diff_c > 999000);
}

TEST_CASE("forKey streams are independent of draw order", "[prng]") {
  Pcg32 k5 = Pcg32::forKey(1, 5);
  Pcg32 k6 = Pcg32::forKey(1, 6);
  Pcg32 k5_again = Pcg32::forKey(1, 5);
  CHECK(k5.nextU64() == k5_again.nextU64());
  CHECK(Pcg32::forKey(1, 5).nextU64() != k6.nextU64());
  CHECK(Pcg32::forKey(2, 5).nextU64() != Pcg32::forKey(1, 5).nextU64());
}

TEST_CASE("derived draws have the right range and moments", "[prng]") {
  Pcg32 rng(99, 1);
  const int n = 200000;
  double sum = 0, sum2 = 0, usum = 0;
  std::vector<int> counts(7, 0);
  for (int i = 0; i < n; ++i) {
    const double u = rng.uniform01();
    REQUIRE(u >= 0.0);
    REQUIRE(u < 1.0);
    usum += u;
    const auto k = rng.uniformInt(7);
    REQUIRE(k < 7);
    counts[k]++;
    const double g = rng.normal();
    sum += g;
    sum2 += g * g;
  }
  CHECK(usum / n == Approx(0.5).margin(0.005));
  CHECK(sum / n == Approx(0.0).margin(0.01));
  CHECK(sum2 / n == Approx(1.0).margin(0.02));
  for (int c : counts) CHECK(c == Approx(n / 7.0).epsilon(0.03));
}

TEST_CASE("shuffle is a permutation and is reproducible", "[prng]") {
  std::vector<int> v(1000), w;
  std::iota(v.begin(), v.end(), 0);
  w = v;
  Pcg32 a(3, 3), b(3, 3);
  a.shuffle(v);
  b.shuffle(w);
  CHECK(v == w);
  std::vector<int> sorted = v;
  std::sort(sorted.begin(), sorted.end());
  for (int i = 0; i < 1000; ++i) REQUIRE(sorted[i] == i);
  int fixed_points = 0;
  for (int i = 0; i < 1000; ++i) fixed_points += (v[i] == i);
  CHECK(fixed_points < 10);
}

TEST_CASE("fnv1a64 matches the FNV reference values", "[prng]") {
  CHECK(cvml::fnv1a64("") == 0xcbf29ce484222325ULL);
  CHECK(cvml::fnv1a64("a") == 0xaf63dc4c8601ec8cULL);
  CHECK(cvml::fnv1a64("foobar") == 0x85944171f73967e8ULL);
}
