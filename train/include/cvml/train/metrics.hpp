#pragma once
// The paper's evaluation metrics (Xia et al., ECCV 2022, Sec. 4.2), computed on LibTorch tensors.
//
// Frames: heat maps are B x H x W, row-major, in the satellite patch's pixel frame (x = column to
// the right, y = row downwards, pixel (0,0) the top-left corner of the top-left cell; cell (i, j)
// spans x in [j, j+1), y in [i, i+1) and has its centre at (j + 0.5, i + 0.5)). Ground truth
// positions are given in that frame, in cells of the heat map (continuous, not rounded).
// Metres: each sample has its own metres per heat-map cell (the patch's m/px times the patch-to-
// heat-map downscale), so VIGOR's per-city resolutions are handled exactly.
//
// - Localisation error: distance in metres between the ground truth and the centre of the heat
//   map's most probable cell (the mode; the paper's "mean / median error").
// - Probability at ground truth: the heat map's value in the cell that contains the ground truth
//   (the paper's "probability at GT", higher is better; 1/(H*W) for a uniform map).
// - Orientation classification: accuracy of argmax over the orientation logits (16 classes,
//   class k = k * 22.5 deg).
// - Temperature calibration (post-hoc, Guo et al., ICML 2017, "On calibration of modern neural
//   networks"): the heat map softmax(logits / T) with the T that maximises the mean log-probability
//   of the ground truth's cell on validation data. The network is trained towards a Gaussian target
//   (train.target_sigma_px) whose blur it reproduces even where it knows the camera's cell, so its
//   raw maps are flatter than its errors warrant (T < 1 sharpens them); an over-confident network
//   gets T > 1. T changes no argmax, so no error metric; it is the counterpart of CVR's Gaussian,
//   whose sigma is likewise fitted on the validation errors.

#include <ATen/ATen.h>

#include <cstddef>
#include <vector>

namespace cvml::train {

struct LocalizationMetrics {
  std::vector<double> error_m;     // per sample
  std::vector<double> prob_at_gt;  // per sample
  double mean_error_m = 0.0;
  double median_error_m = 0.0;  // mean of the two middle values for even counts
  double mean_prob_at_gt = 0.0;
};

// (B x 2) float64 tensor of the mode's cell centre (x, y) for each B x H x W heat map.
at::Tensor heatmapMode(const at::Tensor& heatmaps);

// heatmaps: B x H x W probabilities (each map sums to 1; checked within 1e-3).
// gt_xy: B x 2 ground truth (x, y) in heat-map cells. metres_per_cell: B (or a 1-element tensor).
// Throws cvml::Error("metrics", ...) on shape mismatches, non-normalised maps or a ground truth
// outside its map.
LocalizationMetrics localizationMetrics(const at::Tensor& heatmaps, const at::Tensor& gt_xy,
                                        const at::Tensor& metres_per_cell);

// The maximum-likelihood temperature of heat maps, accumulated over batches in one pass: the mean
// negative log-likelihood of the true cell, -log softmax(z / T)[gt], on a grid of T = 2^(k/4) for
// k = -16 ... 8 (1/16 ... 4), refined by a parabola in log T through the best grid point and its
// neighbours (the likelihood is concave in 1/T). A best T on the grid's edge is returned as is.
class TemperatureFit {
 public:
  TemperatureFit();
  // logits: B x H x W or B x 1 x H x W (any device, float type); gt_xy: B x 2 in heat-map cells as
  // localizationMetrics'. Samples whose truth lies outside the map (semi-positives) are skipped.
  void add(const at::Tensor& logits, const at::Tensor& gt_xy);
  std::size_t samples() const { return n_; }
  const std::vector<double>& grid() const { return t_; }
  std::vector<double> meanNll() const;  // per grid temperature
  double temperature() const;           // NaN before any sample
 private:
  std::vector<double> t_, sum_;
  std::size_t n_ = 0;
};

// logits: B x K, labels: B (int64 in [0, K)). Fraction of argmax == label.
double orientationAccuracy(const at::Tensor& logits, const at::Tensor& labels);

}  // namespace cvml::train
