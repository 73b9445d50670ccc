#include <algorithm>
#include <cmath>
#include <vector>

#include "cvml/common/error.hpp"
#include "cvml/train/metrics.hpp"
#include "torch_catch.hpp"

using namespace cvml::train;

TEST_CASE("localisation metrics on maps with a known mode", "[metrics]") {
  // Two 8 x 10 maps: a delta at cell (row 2, col 7), and a uniform map.
  at::Tensor maps = at::zeros({2, 8, 10}, at::kFloat);
  maps[0][2][7] = 1.0;
  maps[1].fill_(1.0 / 80);
  // Ground truth for sample 0 at (x, y) = (4.5, 6.5): mode centre (7.5, 2.5) is 3, 4 cells away.
  const at::Tensor gt = at::tensor({4.5, 6.5, 7.2, 2.9}, at::kDouble).reshape({2, 2});
  const at::Tensor mpc = at::tensor({0.5, 2.0}, at::kDouble);
  const LocalizationMetrics m = localizationMetrics(maps, gt, mpc);
  CHECK(m.error_m[0] == Approx(2.5));  // 5 cells * 0.5 m
  // Uniform map: argmax is the first cell, centre (0.5, 0.5).
  CHECK(m.error_m[1] == Approx(std::hypot(6.7, 2.4) * 2.0));
  CHECK(m.prob_at_gt[0] == 0.0);
  CHECK(m.prob_at_gt[1] == Approx(1.0 / 80));
  CHECK(m.mean_error_m == Approx((m.error_m[0] + m.error_m[1]) / 2));
  CHECK(m.median_error_m == Approx(m.mean_error_m));
}

TEST_CASE("probability at ground truth reads the containing cell", "[metrics]") {
  at::Tensor maps = at::zeros({1, 4, 4}, at::kDouble);
  maps[0][1][2] = 0.75;
  maps[0][3][3] = 0.25;
  const LocalizationMetrics m =
      localizationMetrics(maps, at::tensor({2.99, 1.01}, at::kDouble).reshape({1, 2}), at::tensor({1.0}, at::kDouble));
  CHECK(m.prob_at_gt[0] == 0.75);
  CHECK(m.error_m[0] == Approx(std::hypot(2.5 - 2.99, 1.5 - 1.01)));
}

TEST_CASE("metrics refuse malformed input", "[metrics]") {
  const at::Tensor maps = at::ones({1, 4, 4}, at::kDouble);  // sums to 16
  CHECK_THROWS_AS(localizationMetrics(maps, at::zeros({1, 2}), at::ones({1})), cvml::Error);
  const at::Tensor ok = at::full({1, 4, 4}, 1.0 / 16, at::kDouble);
  CHECK_THROWS_AS(localizationMetrics(ok, at::full({1, 2}, 4.0), at::ones({1})), cvml::Error);
  CHECK_THROWS_AS(localizationMetrics(ok, at::zeros({2, 2}), at::ones({1})), cvml::Error);
}

TEST_CASE("orientation accuracy", "[metrics]") {
  at::Tensor logits = at::zeros({4, 16});
  logits[0][3] = 1;
  logits[1][5] = 1;
  logits[2][0] = 1;
  logits[3][15] = 1;
  const at::Tensor labels = at::tensor({3, 5, 1, 15}, at::kLong);
  CHECK(orientationAccuracy(logits, labels) == Approx(0.75));
  CHECK_THROWS_AS(orientationAccuracy(logits, at::tensor({0, 16, 0, 0}, at::kLong)), cvml::Error);
}

namespace {

// Squared distance of cell (i, j) of an n x n map from its middle cell.
double r2(int i, int j, int n) {
  const int c = n / 2;
  return static_cast<double>((i - c) * (i - c) + (j - c) * (j - c));
}

// Logits of a discretised isotropic Gaussian of variance s2 around the middle cell of an n x n map
// (softmax(z / T) is that Gaussian with variance s2 * T), repeated once per truth: the truths put
// round(total * q) samples on each cell, q the discretised Gaussian of variance v2. Returns the
// fit; `expected` gets the exact maximum-likelihood T: softmax(z / T) is an exponential family in
// r^2, so its likelihood is largest where the model's mean r^2 equals the samples' (bisection).
TemperatureFit fitGaussianFamily(double s2, double v2, int n, double total, double& expected) {
  std::vector<double> q(static_cast<std::size_t>(n * n));
  double qs = 0;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) qs += q[static_cast<std::size_t>(i * n + j)] = std::exp(-r2(i, j, n) / (2 * v2));
  at::Tensor z = at::empty({n, n}, at::kFloat);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) z[i][j] = static_cast<float>(-r2(i, j, n) / (2 * s2));
  std::vector<double> gt;
  double count = 0, sum_r2 = 0;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const int c = static_cast<int>(std::lround(total * q[static_cast<std::size_t>(i * n + j)] / qs));
      for (int k = 0; k < c; ++k) gt.insert(gt.end(), {j + 0.25, i + 0.75});  // anywhere inside the cell
      count += c;
      sum_r2 += c * r2(i, j, n);
    }
  const auto b = static_cast<int64_t>(gt.size() / 2);
  TemperatureFit fit;
  const at::Tensor logits = z.unsqueeze(0).expand({b, n, n}).contiguous();
  const at::Tensor truth = at::tensor(gt, at::kDouble).reshape({b, 2});
  for (int64_t first = 0; first < b; first += 500) {  // in batches, as a validation pass adds them
    const int64_t e = std::min(b, first + 500);
    fit.add(logits.slice(0, first, e).unsqueeze(1), truth.slice(0, first, e));  // B x 1 x H x W
  }
  const auto modelMeanR2 = [&](double t) {
    double w = 0, m = 0;
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n; ++j) {
        const double p = std::exp(-r2(i, j, n) / (2 * s2 * t));
        w += p;
        m += p * r2(i, j, n);
      }
    return m / w;
  };
  double lo = 1e-3, hi = 100;
  for (int it = 0; it < 200; ++it) {
    const double mid = std::sqrt(lo * hi);
    (modelMeanR2(mid) < sum_r2 / count ? lo : hi) = mid;
  }
  expected = std::sqrt(lo * hi);
  return fit;
}

}  // namespace

TEST_CASE("temperature calibration: the maximum-likelihood T of a Gaussian family", "[metrics]") {
  double expected = 0;
  // Maps twice as wide as the truths' spread (the network's trained-in blur): T ~ 1.2 / 4 = 0.3.
  const TemperatureFit sharpen = fitGaussianFamily(4.0, 1.2, 41, 4000, expected);
  CHECK(expected == Approx(0.3).epsilon(0.03));
  CHECK(sharpen.temperature() == Approx(expected).epsilon(0.01));
  CHECK(sharpen.samples() > 3900);
  // Over-confident maps are softened: T ~ 6 / 4 = 1.5 (1.45: rounding the counts to whole samples
  // empties the wider Gaussian's far tail).
  const TemperatureFit soften = fitGaussianFamily(4.0, 6.0, 41, 4000, expected);
  CHECK(expected == Approx(1.5).epsilon(0.05));
  CHECK(soften.temperature() == Approx(expected).epsilon(0.01));
  // The mean negative log-likelihood on the grid is lowest at the grid point nearest the fit.
  const auto nll = soften.meanNll();
  const auto& grid = soften.grid();
  REQUIRE(nll.size() == grid.size());
  const auto best = std::min_element(nll.begin(), nll.end()) - nll.begin();
  CHECK(std::abs(std::log(grid[static_cast<std::size_t>(best)] / soften.temperature())) <= std::log(2.0) / 8 + 1e-9);
  // Beyond the grid (maps 40x narrower in variance than the truths): its edge, 4.
  CHECK(fitGaussianFamily(0.1, 4.0, 41, 500, expected).temperature() == 4.0);
}

TEST_CASE("temperature calibration skips truths outside the map and refuses malformed input", "[metrics]") {
  TemperatureFit fit;
  CHECK(std::isnan(fit.temperature()));
  const at::Tensor z = at::zeros({2, 4, 4});
  fit.add(z, at::tensor({1.5, 1.5, -0.5, 2.0}, at::kDouble).reshape({2, 2}));  // the second is a semi-positive's
  CHECK(fit.samples() == 1);
  // A flat map's likelihood does not depend on T: every grid value is log 16.
  for (double v : fit.meanNll()) CHECK(v == Approx(std::log(16.0)));
  CHECK_THROWS_AS(fit.add(at::zeros({2, 16}), at::zeros({2, 2})), cvml::Error);
  CHECK_THROWS_AS(fit.add(z, at::zeros({3, 2})), cvml::Error);
}
