#pragma once
// The paper's losses (Xia et al., ECCV 2022, Sec. 3.3): L = L_out + beta * L_sim, beta = 1e4.
//
// L_out: cross-entropy over the L x L cells between the predicted heat map softmax(logits) and the
//   target -- the one-hot camera cell smoothed by a Gaussian (the paper's sigma = 4 px at L = 512,
//   scaled to L; train.target_sigma_px sets another), normalised to sum 1 (loader::gaussianTarget):
//   mean over the batch of -sum_ij target_ij log p_ij.
// L_sim: infoNCE on the N x N matching scores M with temperature tau = 0.1. Each cell's weight w is
//   the target max-pooled to N x N (kernel L / N); positives are the cells whose w is at least 1e-2
//   of the target's own peak (the others get weight 0); w is renormalised to sum 1 per sample, and
//   L_sim = mean over the batch of -sum_c w_c log softmax_c(M / tau).
//   The floor is relative because the seed code thresholds its Gaussian before normalising it
//   (exp(-d^2 / 2 sigma^2), peak 1, at 1e-2: the cells that come within 3.03 sigma of the camera).
//   An absolute 1e-2 on the normalised target would drop every cell at L = 512, sigma = 4 (its peak
//   is 1 / (2 pi 16) = 0.0099) and L_sim would be 0.
// Orientation negatives (cvml's, train.orientation_negatives; not in the paper): both losses also
//   take R maps per sample, logits [B, R, L, L] and matching [B, R, N, N], map 0 from the aligned
//   panorama and maps 1 .. R-1 from the same panorama circularly shifted (orientationNegatives);
//   the target lies on map 0 and the softmax runs over all R maps' cells together -- the softmax
//   of the 16-orientation test, so the network learns to make a wrong heading's map lower. With
//   R = 1 (or a [B, L, L] input) they are the paper's losses above.
// CVR: MSE between the predicted and the true offset from the patch centre over half the patch size.

#include <torch/torch.h>

#include "cvml/common/prng.hpp"

namespace cvml::train {

inline constexpr double kDefaultBeta = 1e4;
inline constexpr double kDefaultTemperature = 0.1;
inline constexpr double kPositiveWeightFloor = 1e-2;

// logits [B, L, L] or [B, R, L, L], target [B, L, L] (each sums to 1). Scalar.
torch::Tensor heatmapLoss(const torch::Tensor& logits, const torch::Tensor& target);
// The infoNCE weights [B, N, N] of a target [B, L, L] (see above; floor is relative to each
// sample's peak).
torch::Tensor infoNceWeights(const torch::Tensor& target, std::int64_t cells, double floor = kPositiveWeightFloor);
// matching [B, N, N] or [B, R, N, N], target [B, L, L]. Scalar.
torch::Tensor infoNceLoss(const torch::Tensor& matching, const torch::Tensor& target,
                          double temperature = kDefaultTemperature, double floor = kPositiveWeightFloor);
// The ground batch of the orientation negatives: ground [B, 3, H, W] panoramas (W a multiple of
// 16) -> [B (1 + K), 3, H, W], row b (1 + K) the panorama b itself and rows b (1 + K) + r,
// r = 1 .. K, panorama b circularly shifted by k_r W / 16 columns (content moves right, as the
// loader's orientation test: a k_r * 22.5 deg turn). 0 <= K <= 15. Returns the k's too, [B, K].
// The k's of one panorama are distinct, drawn from 1 .. 15 one after another by `rng` (per sample,
// in row order), each with probability proportional to its weight among the turns not drawn yet:
// right_angle_share / 3 for each of the right-angle turns k = 4, 8, 12 (90, 180, 270 deg) and
// (1 - right_angle_share) / 12 for each of the twelve others. So at K = 1 a negative is a right-angle
// turn with probability right_angle_share; the default 3 / 15 weighs all 15 turns alike (uniform
// sampling without replacement). Zero-weight turns are drawn only once no other turn is left.
// A city laid out on a grid looks alike after a right-angle turn: those are the orientation test's
// commonest errors, and a share above 3 / 15 shows them to the network more often.
inline constexpr double kUniformRightAngleShare = 3.0 / 15.0;
struct OrientationNegatives {
  torch::Tensor ground;  // [B (1 + K), 3, H, W]
  torch::Tensor shifts;  // int64 [B, K]: k_r of each copy
};
OrientationNegatives orientationNegatives(const torch::Tensor& ground, int negatives, Pcg32& rng,
                                          double right_angle_share = kUniformRightAngleShare);
// Orientation negatives for part of a batch (train.orientation_negatives_fraction): the first
// `turned` of the B samples have `maps` = 1 + K maps each (their aligned panorama and its K turned
// copies), the other B - turned one map, so the rows are [turned * maps + (B - turned), ...] in
// that order (the network's output for orientationNegatives(first `turned` panoramas) followed by
// the other panoramas). The losses below are the mean over the B samples of each sample's loss as
// above (its softmax over its own maps): (turned * loss(first part) + (B - turned) * loss(rest)) / B.
// 0 <= turned <= B; turned = B is the [B, R, ...] form, turned = 0 the plain one.
struct TurnedRows {
  std::int64_t turned = 0, maps = 1;
};
torch::Tensor heatmapLoss(const torch::Tensor& logit_rows, const torch::Tensor& target, TurnedRows layout);
torch::Tensor infoNceLoss(const torch::Tensor& matching_rows, const torch::Tensor& target, TurnedRows layout,
                          double temperature = kDefaultTemperature, double floor = kPositiveWeightFloor);
// CVR: prediction [B, 2], camera [B, 2] in satellite pixels, L the satellite side in px. Scalar.
torch::Tensor cvrLoss(const torch::Tensor& prediction, const torch::Tensor& camera_px, std::int64_t satellite_size);
// The offset target of CVR: (camera - L/2) / (L/2).
torch::Tensor cvrTarget(const torch::Tensor& camera_px, std::int64_t satellite_size);

}  // namespace cvml::train
