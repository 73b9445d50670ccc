#include "cvml/common/prng.hpp"

#include <cmath>

namespace cvml {

std::uint64_t SplitMix64::mix(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

std::uint64_t SplitMix64::next() {
  state_ += 0x9e3779b97f4a7c15ULL;
  return mix(state_);
}

Pcg32::Pcg32(std::uint64_t seed, std::uint64_t stream) {
  state_ = 0;
  inc_ = (stream << 1u) | 1u;
  nextU32();
  state_ += seed;
  nextU32();
}

Pcg32 Pcg32::forKey(std::uint64_t seed, std::uint64_t key) {
  SplitMix64 sm(seed ^ SplitMix64::mix(key + 0x9e3779b97f4a7c15ULL));
  const std::uint64_t state = sm.next();
  return Pcg32(state, key);
}

std::uint32_t Pcg32::nextU32() {
  const std::uint64_t old = state_;
  state_ = old * 6364136223846793005ULL + inc_;
  const auto xorshifted = static_cast<std::uint32_t>(((old >> 18u) ^ old) >> 27u);
  const auto rot = static_cast<std::uint32_t>(old >> 59u);
  return (xorshifted >> rot) | (xorshifted << ((-rot) & 31u));
}

std::uint64_t Pcg32::nextU64() {
  const std::uint64_t hi = nextU32();
  const std::uint64_t lo = nextU32();
  return (hi << 32) | lo;
}

double Pcg32::uniform01() {
  const std::uint64_t hi = nextU32();
  const std::uint64_t lo = nextU32();
  const std::uint64_t bits53 = (hi << 21) | (lo >> 11);
  return static_cast<double>(bits53) * 0x1.0p-53;
}

std::uint32_t Pcg32::uniformInt(std::uint32_t n) {
  // Lemire, "Fast random integer generation in an interval", ACM TOMACS 2019.
  std::uint64_t m = static_cast<std::uint64_t>(nextU32()) * n;
  auto low = static_cast<std::uint32_t>(m);
  if (low < n) {
    const std::uint32_t threshold = (0u - n) % n;
    while (low < threshold) {
      m = static_cast<std::uint64_t>(nextU32()) * n;
      low = static_cast<std::uint32_t>(m);
    }
  }
  return static_cast<std::uint32_t>(m >> 32);
}

double Pcg32::normal() {
  if (has_spare_normal_) {
    has_spare_normal_ = false;
    return spare_normal_;
  }
  double u, v, s;
  do {
    u = 2.0 * uniform01() - 1.0;
    v = 2.0 * uniform01() - 1.0;
    s = u * u + v * v;
  } while (s >= 1.0 || s == 0.0);
  const double f = std::sqrt(-2.0 * std::log(s) / s);
  spare_normal_ = v * f;
  has_spare_normal_ = true;
  return u * f;
}

}  // namespace cvml
