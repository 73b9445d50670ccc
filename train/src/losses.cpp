#include "cvml/train/losses.hpp"

#include <array>

#include "cvml/common/error.hpp"

namespace F = torch::nn::functional;

namespace cvml::train {

namespace {

// -sum over the first map's cells of target * log softmax over all R maps' cells, mean over the
// batch. scores [B, R, n, n], weights [B, n, n].
torch::Tensor firstMapCrossEntropy(const torch::Tensor& scores, const torch::Tensor& weights) {
  const std::int64_t cells = weights.size(1) * weights.size(2);
  const torch::Tensor logp = torch::log_softmax(scores.flatten(1), 1).narrow(1, 0, cells);
  return -(weights.flatten(1) * logp).sum(1).mean();
}

// [B, n, n] -> [B, 1, n, n]; [B, R, n, n] as it is.
torch::Tensor withMaps(const torch::Tensor& scores) {
  return scores.dim() == 3 ? scores.unsqueeze(1) : scores;
}

// The batch-mean loss of rows [turned maps + (B - turned), n, n] (see losses.hpp) from `loss`, the
// loss of [b, R, n, n] scores against target rows.
template <class Loss>
torch::Tensor partlyTurned(const torch::Tensor& rows, const torch::Tensor& target, TurnedRows layout, const char* what,
                           Loss loss) {
  const std::int64_t B = target.size(0), turned = layout.turned, maps = layout.maps;
  if (rows.dim() != 3 || target.dim() != 3 || maps < 1 || turned < 0 || turned > B ||
      rows.size(0) != turned * maps + (B - turned))
    throw Error("train", std::string(what) +
                             ": rows must be [turned * maps + (B - turned), n, n] for a target of B samples, "
                             "0 <= turned <= B");
  const std::int64_t n_rows = turned * maps;
  // All or none turned: the one-part loss itself (no rescaling, so bit for bit the [B, R] form).
  if (turned == B) return loss(rows.view({B, maps, rows.size(1), rows.size(2)}), target);
  if (turned == 0) return loss(rows.unsqueeze(1), target);
  const torch::Tensor first =
      loss(rows.narrow(0, 0, n_rows).view({turned, maps, rows.size(1), rows.size(2)}), target.narrow(0, 0, turned));
  const torch::Tensor rest =
      loss(rows.narrow(0, n_rows, B - turned).unsqueeze(1), target.narrow(0, turned, B - turned));
  return (first * static_cast<double>(turned) + rest * static_cast<double>(B - turned)) / static_cast<double>(B);
}

}  // namespace

torch::Tensor heatmapLoss(const torch::Tensor& logit_rows, const torch::Tensor& target, TurnedRows layout) {
  return partlyTurned(logit_rows, target, layout, "heatmapLoss",
                      [](const torch::Tensor& l, const torch::Tensor& t) { return heatmapLoss(l, t); });
}

torch::Tensor infoNceLoss(const torch::Tensor& matching_rows, const torch::Tensor& target, TurnedRows layout,
                          double temperature, double floor) {
  return partlyTurned(
      matching_rows, target, layout, "infoNceLoss",
      [&](const torch::Tensor& m, const torch::Tensor& t) { return infoNceLoss(m, t, temperature, floor); });
}

torch::Tensor heatmapLoss(const torch::Tensor& logits, const torch::Tensor& target) {
  if (target.dim() != 3 || (logits.dim() != 3 && logits.dim() != 4) || logits.size(0) != target.size(0) ||
      logits.size(-1) != target.size(2) || logits.size(-2) != target.size(1))
    throw Error("train", "heatmapLoss: logits must be [B, L, L] or [B, R, L, L] and the target [B, L, L]");
  return firstMapCrossEntropy(withMaps(logits), target);
}

torch::Tensor infoNceWeights(const torch::Tensor& target, std::int64_t cells, double floor) {
  if (target.dim() != 3 || target.size(1) % cells != 0 || target.size(2) != target.size(1))
    throw Error("train", "infoNceWeights: target must be [B, L, L] with N dividing L");
  const std::int64_t k = target.size(1) / cells;
  torch::Tensor w = F::max_pool2d(target.unsqueeze(1), F::MaxPool2dFuncOptions(k)).squeeze(1);  // [B, N, N]
  const torch::Tensor peak = w.amax({1, 2}, true);                                              // the target's maximum
  w = w * (w >= floor * peak).to(w.scalar_type());
  const torch::Tensor sum = w.flatten(1).sum(1).clamp_min(1e-30).view({-1, 1, 1});
  return w / sum;
}

torch::Tensor infoNceLoss(const torch::Tensor& matching, const torch::Tensor& target, double temperature,
                          double floor) {
  if ((matching.dim() != 3 && matching.dim() != 4) || matching.size(-1) != matching.size(-2) ||
      matching.size(0) != target.size(0))
    throw Error("train", "infoNceLoss: matching must be [B, N, N] or [B, R, N, N]");
  const torch::Tensor w = infoNceWeights(target, matching.size(-1), floor).detach();
  return firstMapCrossEntropy(withMaps(matching) / temperature, w);
}

OrientationNegatives orientationNegatives(const torch::Tensor& ground, int negatives, Pcg32& rng,
                                          double right_angle_share) {
  if (ground.dim() != 4 || ground.size(3) % 16 != 0)
    throw Error("train", "orientationNegatives: ground must be [B, 3, H, W] with W a multiple of 16");
  if (negatives < 0 || negatives > 15) throw Error("train", "orientationNegatives: 0 to 15 negatives per panorama");
  if (!(right_angle_share >= 0 && right_angle_share <= 1))
    throw Error("train", "orientationNegatives: the right-angle share must be within 0 .. 1");
  const std::int64_t B = ground.size(0), step = ground.size(3) / 16;
  // Each turn's weight: the share split over the three right-angle turns, the rest over the twelve
  // others. Equal weights (share 3 / 15) make this plain sampling without replacement.
  std::array<double, 16> weight{};
  for (int k = 1; k <= 15; ++k) weight[k] = k % 4 == 0 ? right_angle_share / 3 : (1 - right_angle_share) / 12;
  std::vector<torch::Tensor> rows;
  rows.reserve(static_cast<std::size_t>(B * (1 + negatives)));
  OrientationNegatives out;
  out.shifts = torch::empty({B, negatives}, torch::kLong);
  auto k_of = out.shifts.accessor<std::int64_t, 2>();
  for (std::int64_t b = 0; b < B; ++b) {
    std::vector<int> left(15);  // the turns not drawn yet for this panorama, in increasing order
    for (int k = 1; k <= 15; ++k) left[static_cast<std::size_t>(k - 1)] = k;
    rows.push_back(ground[b]);
    for (int r = 0; r < negatives; ++r) {
      double total = 0;
      for (int k : left) total += weight[k];
      std::size_t pick = left.size() - 1;
      if (total > 0) {
        // The first turn whose running weight passes u (the last one if rounding leaves u beyond).
        double u = rng.uniform01() * total;
        for (std::size_t i = 0; i < left.size(); ++i) {
          if (weight[left[i]] > 0 && u < weight[left[i]]) {
            pick = i;
            break;
          }
          u -= weight[left[i]];
        }
        while (weight[left[pick]] == 0) --pick;  // never a zero-weight turn while others weigh
      } else {
        pick = rng.uniformInt(static_cast<std::uint32_t>(left.size()));  // only zero-weight turns are left
      }
      const int k = left[pick];
      left.erase(left.begin() + static_cast<std::ptrdiff_t>(pick));
      k_of[b][r] = k;
      rows.push_back(torch::roll(ground[b], {k * step}, {2}));
    }
  }
  out.ground = torch::stack(rows);
  return out;
}

torch::Tensor cvrTarget(const torch::Tensor& camera_px, std::int64_t satellite_size) {
  const double half = satellite_size / 2.0;
  return (camera_px - half) / half;
}

torch::Tensor cvrLoss(const torch::Tensor& prediction, const torch::Tensor& camera_px, std::int64_t satellite_size) {
  return F::mse_loss(prediction, cvrTarget(camera_px, satellite_size));
}

}  // namespace cvml::train
