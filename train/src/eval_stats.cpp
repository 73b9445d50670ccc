#include "cvml/train/eval_stats.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <string>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml::train {

Summary summarize(const std::vector<double>& values) {
  Summary s;
  s.n = values.size();
  if (s.n == 0) {
    s.mean = s.median = s.std = std::nan("");
    return s;
  }
  double sum = 0;
  for (double v : values) sum += v;
  s.mean = sum / s.n;
  double sq = 0;
  for (double v : values) sq += (v - s.mean) * (v - s.mean);
  s.std = std::sqrt(sq / s.n);
  std::vector<double> sorted = values;
  std::sort(sorted.begin(), sorted.end());
  s.median = s.n % 2 ? sorted[s.n / 2] : 0.5 * (sorted[s.n / 2 - 1] + sorted[s.n / 2]);
  return s;
}

double shareWithin(const std::vector<double>& values, double radius) {
  if (!(radius >= 0))
    throw Error("eval", "share within a radius: the radius must be >= 0, got " + formatDouble(radius));
  if (values.empty()) return std::nan("");
  const auto within = std::count_if(values.begin(), values.end(), [&](double v) { return v <= radius; });
  return static_cast<double>(within) / static_cast<double>(values.size());
}

std::vector<RankingPoint> rankingCurve(const std::vector<double>& errors, const std::vector<double>& confidence,
                                       const std::vector<double>& percents) {
  if (errors.size() != confidence.size())
    throw Error("eval", "ranking: " + std::to_string(errors.size()) + " errors but " +
                            std::to_string(confidence.size()) + " confidences");
  std::vector<std::size_t> order(errors.size());
  std::iota(order.begin(), order.end(), std::size_t{0});
  std::stable_sort(order.begin(), order.end(),
                   [&](std::size_t a, std::size_t b) { return confidence[a] > confidence[b]; });
  std::vector<RankingPoint> out;
  for (double p : percents) {
    if (!(p > 0 && p <= 100)) throw Error("eval", "ranking: percent " + formatDouble(p) + " is outside (0, 100]");
    const auto k = static_cast<std::size_t>(std::ceil(p / 100.0 * static_cast<double>(errors.size()) - 1e-9));
    std::vector<double> top;
    top.reserve(k);
    for (std::size_t i = 0; i < k; ++i) top.push_back(errors[order[i]]);
    out.push_back({p, summarize(top)});
  }
  return out;
}

namespace {
double phi(double z) {
  return 0.5 * std::erfc(-z / std::sqrt(2.0));
}
double mass1d(double lo, double hi, double mu, double sigma) {
  return phi((hi - mu) / sigma) - phi((lo - mu) / sigma);
}
}  // namespace

double gaussianCellProbability(double mx, double my, double sigma, double tx, double ty, int size) {
  if (!(sigma > 0) || !std::isfinite(sigma))
    throw Error("eval", "Gaussian sigma must be finite and > 0, got " + formatDouble(sigma));
  if (size < 1) throw Error("eval", "map size must be >= 1");
  if (!(tx >= 0 && tx < size && ty >= 0 && ty < size)) return 0.0;  // no cell holds it
  const double cx = std::floor(tx), cy = std::floor(ty);
  const double cell = mass1d(cx, cx + 1, mx, sigma) * mass1d(cy, cy + 1, my, sigma);
  const double map = mass1d(0, size, mx, sigma) * mass1d(0, size, my, sigma);
  // A mean far outside the map leaves (numerically) no mass on it: the cell then gets none either.
  return map > 0 ? cell / map : 0.0;
}

double isotropicSigma(const std::vector<double>& dx, const std::vector<double>& dy) {
  if (dx.size() != dy.size() || dx.empty()) throw Error("eval", "sigma of no errors");
  double sq = 0;
  for (std::size_t i = 0; i < dx.size(); ++i) sq += dx[i] * dx[i] + dy[i] * dy[i];
  return std::sqrt(sq / (2.0 * dx.size()));
}

double classAngleError(int predicted, int truth, int classes) {
  if (classes < 1) throw Error("eval", "orientation classes must be >= 1");
  const int d = ((predicted - truth) % classes + classes) % classes;
  return std::min(d, classes - d) * 360.0 / classes;
}

SignTest signTest(const std::vector<double>& a, const std::vector<double>& b) {
  if (a.size() != b.size()) throw Error("eval", "sign test of unpaired values");
  SignTest t;
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (a[i] == b[i]) continue;
    ++t.n;
    if (a[i] < b[i]) ++t.wins;
  }
  if (t.n == 0) return t;
  // P(S >= wins) = sum_{j >= wins} C(n, j) / 2^n, summed in log space (n may be thousands).
  const double n = static_cast<double>(t.n);
  double p = 0;
  for (std::size_t j = t.wins; j <= t.n; ++j) {
    const double jj = static_cast<double>(j);
    p += std::exp(std::lgamma(n + 1) - std::lgamma(jj + 1) - std::lgamma(n - jj + 1) - n * std::log(2.0));
  }
  t.p_value = std::min(1.0, p);
  return t;
}

std::vector<std::size_t> histogram(const std::vector<double>& values, double lo, double hi, int bins) {
  if (bins < 1 || !(hi > lo)) throw Error("eval", "histogram needs bins >= 1 and hi > lo");
  std::vector<std::size_t> h(static_cast<std::size_t>(bins), 0);
  for (double v : values) {
    if (std::isnan(v)) continue;
    const double f = (v - lo) / (hi - lo) * bins;
    const int i = std::clamp(static_cast<int>(std::floor(f)), 0, bins - 1);
    ++h[static_cast<std::size_t>(i)];
  }
  return h;
}

}  // namespace cvml::train
