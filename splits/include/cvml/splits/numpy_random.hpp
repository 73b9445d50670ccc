#pragma once
// Bit-exact re-implementations of the two random procedures behind the seed's published VIGOR
// validation split, so `--compat seed` reproduces it without Python:
//
// - NumPy's legacy RandomState(seed): MT19937 (Matsumoto & Nishimura 1998) seeded with
//   init_genrand(seed) (mt[0] = seed, mt[i] = 1812433253 * (mt[i-1] ^ (mt[i-1] >> 30)) + i);
//   permutation(n) = arange(n) shuffled by Fisher-Yates from the back, i = n-1 .. 1, with
//   j = random_interval(i): the smallest all-ones mask >= i, then 32-bit draws (64-bit draws,
//   hi word first, when i > 2^32 - 1) masked and rejected while > i.
// - scikit-learn's train_test_split(x, test_size=f, random_state=seed) (shuffle=True, no
//   stratify): n_test = ceil(f * n) in double arithmetic, n_train = n - n_test;
//   perm = RandomState(seed).permutation(n); test = perm[:n_test], train = perm[n_test:].
// Checked against Debian's python3-numpy 1.24 / python3-sklearn 1.2 in tests/splits.

#include <cstddef>
#include <cstdint>
#include <vector>

namespace cvml::splits {

class NumpyLegacyMt19937 {
 public:
  explicit NumpyLegacyMt19937(std::uint32_t seed);
  std::uint32_t nextU32();
  std::uint64_t nextU64();  // (first << 32) | second, as NumPy's mt19937_next64
  // NumPy's random_interval(max): uniform integer in [0, max].
  std::uint64_t interval(std::uint64_t max);

 private:
  void reload();
  std::uint32_t mt_[624];
  int pos_ = 624;
};

// RandomState(seed).permutation(n).
std::vector<std::size_t> numpyPermutation(std::size_t n, std::uint32_t seed);

struct TrainTestIndices {
  std::vector<std::size_t> train;  // in sklearn's order (permutation order)
  std::vector<std::size_t> test;
};
// train_test_split(range(n), test_size=test_size, random_state=seed); 0 < test_size < 1.
TrainTestIndices sklearnTrainTestSplit(std::size_t n, double test_size, std::uint32_t seed);

}  // namespace cvml::splits
