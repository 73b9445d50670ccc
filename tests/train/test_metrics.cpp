#include <catch2/catch.hpp>
#include <cmath>

#include "cvml/common/error.hpp"
#include "cvml/train/metrics.hpp"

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
