#pragma once
// The project's pseudo-random numbers: fixed, documented algorithms, so that one seed gives the
// same stream with every compiler and standard library (std:: distributions do not promise that).
//
// - SplitMix64 (Steele, Lea, Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014;
//   Vigna's public-domain splitmix64.c): used to derive well-mixed 64-bit seeds from keys.
// - Pcg32: PCG XSH-RR 64/32 (O'Neill 2014), exactly pcg32_random_r / pcg32_srandom_r of the
//   reference pcg-c-basic library: 64-bit state, 32-bit output, 2^63 selectable streams.
//
// Derived draws (all consume whole 32-bit outputs in a documented order):
// - uniform01(): 53-bit double in [0, 1): (hi << 21 | lo >> 11) * 2^-53, hi drawn first.
// - uniformInt(n): integer in [0, n), Lemire's multiply-shift with rejection (unbiased).
// - normal(): Marsaglia's polar method; the second variate of each pair is cached.
// - shuffle(): Fisher-Yates from the back: for i = n-1 .. 1 swap(v[i], v[uniformInt(i+1)]).
// Floating-point draws use only +, *, sqrt and log, which glibc computes identically on every
// x86-64 and aarch64 machine we target.

#include <cstddef>
#include <cstdint>
#include <string_view>
#include <utility>
#include <vector>

namespace cvml {

// FNV-1a, 64-bit: a fixed hash of a string, for deriving PRNG keys from names (std::hash is not
// the same across standard libraries).
constexpr std::uint64_t fnv1a64(std::string_view s) {
  std::uint64_t h = 0xcbf29ce484222325ULL;
  for (char c : s) h = (h ^ static_cast<unsigned char>(c)) * 0x100000001b3ULL;
  return h;
}

class SplitMix64 {
 public:
  explicit SplitMix64(std::uint64_t state) : state_(state) {}
  std::uint64_t next();
  // The mixing function alone (no state): a good 64-bit hash of one integer.
  static std::uint64_t mix(std::uint64_t z);

 private:
  std::uint64_t state_;
};

class Pcg32 {
 public:
  // pcg32_srandom_r(initstate = seed, initseq = stream).
  explicit Pcg32(std::uint64_t seed = 0x853c49e6748fea9bULL, std::uint64_t stream = 0xda3e39cb94b95bdbULL);

  // A generator for one (seed, key) pair -- e.g. (--seed, sample index) -- whose stream does not
  // depend on how many other keys were drawn before: the key picks the PCG stream and is mixed
  // into the state through SplitMix64.
  static Pcg32 forKey(std::uint64_t seed, std::uint64_t key);

  std::uint32_t nextU32();
  std::uint64_t nextU64();  // (first << 32) | second
  double uniform01();
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform01(); }
  std::uint32_t uniformInt(std::uint32_t n);  // n >= 1
  double normal();                            // mean 0, standard deviation 1
  double normal(double mean, double sigma) { return mean + sigma * normal(); }

  template <typename T>
  void shuffle(std::vector<T>& v) {
    for (std::size_t i = v.size(); i > 1; --i) {
      const std::size_t j = uniformInt(static_cast<std::uint32_t>(i));
      std::swap(v[i - 1], v[j]);
    }
  }

  std::uint64_t state() const { return state_; }
  std::uint64_t increment() const { return inc_; }

 private:
  std::uint64_t state_ = 0;
  std::uint64_t inc_ = 1;
  bool has_spare_normal_ = false;
  double spare_normal_ = 0.0;
};

}  // namespace cvml
