#include "cvml/splits/numpy_random.hpp"

#include <cmath>
#include <numeric>
#include <string>

#include "cvml/common/error.hpp"

namespace cvml::splits {

NumpyLegacyMt19937::NumpyLegacyMt19937(std::uint32_t seed) {
  mt_[0] = seed;
  for (int i = 1; i < 624; ++i)
    mt_[i] = 1812433253u * (mt_[i - 1] ^ (mt_[i - 1] >> 30)) + static_cast<std::uint32_t>(i);
  pos_ = 624;
}

void NumpyLegacyMt19937::reload() {
  constexpr std::uint32_t kUpper = 0x80000000u, kLower = 0x7fffffffu, kMatrix = 0x9908b0dfu;
  for (int i = 0; i < 624; ++i) {
    const std::uint32_t y = (mt_[i] & kUpper) | (mt_[(i + 1) % 624] & kLower);
    mt_[i] = mt_[(i + 397) % 624] ^ (y >> 1) ^ ((y & 1u) ? kMatrix : 0u);
  }
  pos_ = 0;
}

std::uint32_t NumpyLegacyMt19937::nextU32() {
  if (pos_ >= 624) reload();
  std::uint32_t y = mt_[pos_++];
  y ^= y >> 11;
  y ^= (y << 7) & 0x9d2c5680u;
  y ^= (y << 15) & 0xefc60000u;
  y ^= y >> 18;
  return y;
}

std::uint64_t NumpyLegacyMt19937::nextU64() {
  const std::uint64_t hi = nextU32();
  return (hi << 32) | nextU32();
}

std::uint64_t NumpyLegacyMt19937::interval(std::uint64_t max) {
  if (max == 0) return 0;
  std::uint64_t mask = max;
  mask |= mask >> 1;
  mask |= mask >> 2;
  mask |= mask >> 4;
  mask |= mask >> 8;
  mask |= mask >> 16;
  mask |= mask >> 32;
  std::uint64_t value;
  if (max <= 0xffffffffULL) {
    while ((value = (nextU32() & mask)) > max) {
    }
  } else {
    while ((value = (nextU64() & mask)) > max) {
    }
  }
  return value;
}

std::vector<std::size_t> numpyPermutation(std::size_t n, std::uint32_t seed) {
  std::vector<std::size_t> perm(n);
  std::iota(perm.begin(), perm.end(), std::size_t{0});
  NumpyLegacyMt19937 rng(seed);
  for (std::size_t i = n; i-- > 1;) {
    const std::size_t j = static_cast<std::size_t>(rng.interval(i));
    std::swap(perm[i], perm[j]);
  }
  return perm;
}

TrainTestIndices sklearnTrainTestSplit(std::size_t n, double test_size, std::uint32_t seed) {
  if (!(test_size > 0 && test_size < 1))
    throw Error("split", "test size " + std::to_string(test_size) + " must be in (0, 1)");
  const auto n_test = static_cast<std::size_t>(std::ceil(test_size * static_cast<double>(n)));
  if (n == 0 || n_test >= n)
    throw Error("split", "cannot split " + std::to_string(n) + " samples with test size " + std::to_string(test_size) +
                             ": one side would be empty");
  const std::vector<std::size_t> perm = numpyPermutation(n, seed);
  TrainTestIndices out;
  out.test.assign(perm.begin(), perm.begin() + static_cast<std::ptrdiff_t>(n_test));
  out.train.assign(perm.begin() + static_cast<std::ptrdiff_t>(n_test), perm.end());
  return out;
}

}  // namespace cvml::splits
