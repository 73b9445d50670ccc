#pragma once
// The paper's losses (Xia et al., ECCV 2022, Sec. 3.3): L = L_out + beta * L_sim, beta = 1e4.
//
// L_out: cross-entropy over the L x L cells between the predicted heat map softmax(logits) and the
//   target -- the one-hot camera cell smoothed by a Gaussian (sigma = 4 px at L = 512), normalised
//   to sum 1 (loader::gaussianTarget): mean over the batch of -sum_ij target_ij log p_ij.
// L_sim: infoNCE on the N x N matching scores M with temperature tau = 0.1. Each cell's weight w is
//   the target max-pooled to N x N (kernel L / N); positives are the cells whose w is at least 1e-2
//   of the target's own peak (the others get weight 0); w is renormalised to sum 1 per sample, and
//   L_sim = mean over the batch of -sum_c w_c log softmax_c(M / tau).
//   The floor is relative because the seed code thresholds its Gaussian before normalising it
//   (exp(-d^2 / 2 sigma^2), peak 1, at 1e-2: the cells that come within 3.03 sigma of the camera).
//   An absolute 1e-2 on the normalised target would drop every cell at L = 512, sigma = 4 (its peak
//   is 1 / (2 pi 16) = 0.0099) and L_sim would be 0.
// CVR: MSE between the predicted and the true offset from the patch centre over half the patch size.

#include <torch/torch.h>

namespace cvml::train {

inline constexpr double kDefaultBeta = 1e4;
inline constexpr double kDefaultTemperature = 0.1;
inline constexpr double kPositiveWeightFloor = 1e-2;

// logits [B, L, L], target [B, L, L] (each sums to 1). Scalar.
torch::Tensor heatmapLoss(const torch::Tensor& logits, const torch::Tensor& target);
// The infoNCE weights [B, N, N] of a target [B, L, L] (see above; floor is relative to each
// sample's peak).
torch::Tensor infoNceWeights(const torch::Tensor& target, std::int64_t cells, double floor = kPositiveWeightFloor);
// matching [B, N, N], target [B, L, L]. Scalar.
torch::Tensor infoNceLoss(const torch::Tensor& matching, const torch::Tensor& target,
                          double temperature = kDefaultTemperature, double floor = kPositiveWeightFloor);
// CVR: prediction [B, 2], camera [B, 2] in satellite pixels, L the satellite side in px. Scalar.
torch::Tensor cvrLoss(const torch::Tensor& prediction, const torch::Tensor& camera_px, std::int64_t satellite_size);
// The offset target of CVR: (camera - L/2) / (L/2).
torch::Tensor cvrTarget(const torch::Tensor& camera_px, std::int64_t satellite_size);

}  // namespace cvml::train
