#pragma once
// The statistics of the paper's evaluation (Xia et al., ECCV 2022, Sec. 4.2, Tables 2-4, Figs. 5-6)
// on per-sample values; plain C++ (no LibTorch), so each is testable on hand-made numbers.
//
// Frame: satellite/heat-map pixels of the network's input, x right, y down, (0, 0) the top-left
// corner of the top-left cell; cell (i, j) covers x in [j, j + 1), y in [i, i + 1). Metres = pixels
// times the sample's metres per pixel at that resolution.

#include <cstddef>
#include <cstdint>
#include <vector>

namespace cvml::train {

struct Summary {
  std::size_t n = 0;
  double mean = 0, median = 0;  // median: the mean of the two middle values for even n (NaN when n = 0)
  double std = 0;               // population standard deviation
};
Summary summarize(const std::vector<double>& values);

// The share of `values` at most `radius` (errors in metres: the fraction of samples localized
// within that distance, "recall at r"; an error of exactly r counts as within), in [0, 1]; NaN for
// no values. NaN values count as not within. Throws for a negative or NaN radius.
double shareWithin(const std::vector<double>& values, double radius);

// Fig. 5: the error statistics of the x % most confident samples (confidence = the heat map's peak
// probability), for each fraction in `percents` (e.g. 100, 90, ..., 10). The top x % are the
// ceil(x / 100 * n) samples of highest confidence; ties keep the lower sample index first.
struct RankingPoint {
  double percent = 0;
  Summary errors;
};
std::vector<RankingPoint> rankingCurve(const std::vector<double>& errors, const std::vector<double>& confidence,
                                       const std::vector<double>& percents);

// The probability that an isotropic Gaussian N(mean, sigma^2 I) (pixels) gives the cell that
// contains `truth`, the Gaussian discretised on the size x size map and renormalised over it:
//   P = m(cell) / m(map), m(box) = prod over x, y of [Phi((hi - mu) / sigma) - Phi((lo - mu) / sigma)].
// This is how CVR's point prediction and centre-only get a probability at the ground truth (the
// paper's Table 3: a Gaussian whose sigma comes from validation errors). A truth outside the map
// (a VIGOR semi-positive's camera may lie a few pixels outside its image) has probability 0, as it
// has in a heat map. Throws for sigma <= 0.
double gaussianCellProbability(double mean_x, double mean_y, double sigma, double truth_x, double truth_y, int size);

// The isotropic Gaussian sigma that fits 2-D errors: the per-axis RMS, sqrt(sum(dx^2 + dy^2) / (2 n)).
double isotropicSigma(const std::vector<double>& dx, const std::vector<double>& dy);

// Orientation classes: k * 360 / classes degrees. The circular distance between two classes, in
// degrees within [0, 180].
double classAngleError(int predicted, int truth, int classes = 16);

// The one-sided exact sign test of "a < b" on paired values: n = pairs with a != b, s = pairs with
// a < b; the p-value is P(S >= s) for S ~ Binomial(n, 1/2) (1 when n = 0). What the learning
// benchmark states when it says the model beats centre-only.
struct SignTest {
  std::size_t n = 0, wins = 0;
  double p_value = 1;
};
SignTest signTest(const std::vector<double>& a, const std::vector<double>& b);

// Histogram of values in [lo, hi) with `bins` equal bins (values outside are clamped into the end
// bins).
std::vector<std::size_t> histogram(const std::vector<double>& values, double lo, double hi, int bins);

}  // namespace cvml::train
