#include "cvml/train/losses.hpp"

#include "cvml/common/error.hpp"

namespace F = torch::nn::functional;

namespace cvml::train {

torch::Tensor heatmapLoss(const torch::Tensor& logits, const torch::Tensor& target) {
  if (logits.sizes() != target.sizes() || logits.dim() != 3)
    throw Error("train", "heatmapLoss: logits and target must both be [B, L, L]");
  const torch::Tensor logp = torch::log_softmax(logits.flatten(1), 1);
  return -(target.flatten(1) * logp).sum(1).mean();
}

torch::Tensor infoNceWeights(const torch::Tensor& target, std::int64_t cells, double floor) {
  if (target.dim() != 3 || target.size(1) % cells != 0 || target.size(2) != target.size(1))
    throw Error("train", "infoNceWeights: target must be [B, L, L] with N dividing L");
  const std::int64_t k = target.size(1) / cells;
  torch::Tensor w = F::max_pool2d(target.unsqueeze(1), F::MaxPool2dFuncOptions(k)).squeeze(1);  // [B, N, N]
  const torch::Tensor peak = std::get<0>(w.flatten(1).max(1)).view({-1, 1, 1});                 // the target's maximum
  w = w * (w >= floor * peak).to(w.scalar_type());
  const torch::Tensor sum = w.flatten(1).sum(1).clamp_min(1e-30).view({-1, 1, 1});
  return w / sum;
}

torch::Tensor infoNceLoss(const torch::Tensor& matching, const torch::Tensor& target, double temperature,
                          double floor) {
  if (matching.dim() != 3 || matching.size(1) != matching.size(2))
    throw Error("train", "infoNceLoss: matching must be [B, N, N]");
  const torch::Tensor w = infoNceWeights(target, matching.size(1), floor).detach();
  const torch::Tensor logp = torch::log_softmax(matching.flatten(1) / temperature, 1);
  return -(w.flatten(1) * logp).sum(1).mean();
}

torch::Tensor cvrTarget(const torch::Tensor& camera_px, std::int64_t satellite_size) {
  const double half = satellite_size / 2.0;
  return (camera_px - half) / half;
}

torch::Tensor cvrLoss(const torch::Tensor& prediction, const torch::Tensor& camera_px, std::int64_t satellite_size) {
  return F::mse_loss(prediction, cvrTarget(camera_px, satellite_size));
}

}  // namespace cvml::train
