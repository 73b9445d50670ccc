#include "cvml/train/metrics.hpp"

#include <algorithm>
#include <cmath>
#include <string>

#include "cvml/common/error.hpp"

namespace cvml::train {

namespace {
std::string shapeOf(const at::Tensor& t) {
  std::string s = "[";
  for (int64_t i = 0; i < t.dim(); ++i) s += (i ? " x " : "") + std::to_string(t.size(i));
  return s + "]";
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}
}  // namespace

at::Tensor heatmapMode(const at::Tensor& heatmaps) {
  if (heatmaps.dim() != 3) throw Error("metrics", "heat maps must be B x H x W, got " + shapeOf(heatmaps));
  const int64_t b = heatmaps.size(0), w = heatmaps.size(2);
  const at::Tensor flat_index = heatmaps.reshape({b, -1}).argmax(1).to(at::kDouble);
  const at::Tensor col = at::floor(flat_index / static_cast<double>(w));
  const at::Tensor x = flat_index - col * static_cast<double>(w) + 0.5;
  const at::Tensor y = col + 0.5;
  return at::stack({x, y}, 1);
}

LocalizationMetrics localizationMetrics(const at::Tensor& heatmaps, const at::Tensor& gt_xy,
                                        const at::Tensor& metres_per_cell) {
  if (heatmaps.dim() != 3) throw Error("metrics", "heat maps must be B x H x W, got " + shapeOf(heatmaps));
  const int64_t b = heatmaps.size(0), h = heatmaps.size(1), w = heatmaps.size(2);
  if (gt_xy.dim() != 2 || gt_xy.size(0) != b || gt_xy.size(1) != 2)
    throw Error("metrics", "ground truth must be " + std::to_string(b) + " x 2, got " + shapeOf(gt_xy));
  if (!(metres_per_cell.numel() == b || metres_per_cell.numel() == 1))
    throw Error("metrics", "metres_per_cell must have 1 or " + std::to_string(b) + " values");
  const at::Tensor maps = heatmaps.to(at::kDouble).contiguous();
  const at::Tensor sums = maps.reshape({b, -1}).sum(1);
  if ((sums - 1.0).abs().max().item<double>() > 1e-3)
    throw Error("metrics", "heat maps must be probability maps summing to 1");

  const at::Tensor gt = gt_xy.to(at::kDouble).contiguous();
  const at::Tensor mode = heatmapMode(maps);
  const at::Tensor mpc = metres_per_cell.to(at::kDouble).reshape({-1}).expand({b}).contiguous();
  const at::Tensor err = (mode - gt).pow(2).sum(1).sqrt() * mpc;

  LocalizationMetrics out;
  out.error_m.resize(b);
  out.prob_at_gt.resize(b);
  const auto gt_a = gt.accessor<double, 2>();
  const auto maps_a = maps.accessor<double, 3>();
  const auto err_a = err.accessor<double, 1>();
  for (int64_t i = 0; i < b; ++i) {
    const double gx = gt_a[i][0], gy = gt_a[i][1];
    if (!(gx >= 0 && gx < w && gy >= 0 && gy < h))
      throw Error("metrics", "ground truth (" + std::to_string(gx) + ", " + std::to_string(gy) + ") of sample " +
                                 std::to_string(i) + " is outside its " + std::to_string(w) + " x " +
                                 std::to_string(h) + " map");
    out.error_m[i] = err_a[i];
    out.prob_at_gt[i] = maps_a[i][static_cast<int64_t>(gy)][static_cast<int64_t>(gx)];
  }
  double se = 0, sp = 0;
  for (int64_t i = 0; i < b; ++i) {
    se += out.error_m[i];
    sp += out.prob_at_gt[i];
  }
  out.mean_error_m = b ? se / b : 0.0;
  out.mean_prob_at_gt = b ? sp / b : 0.0;
  out.median_error_m = median(out.error_m);
  return out;
}

TemperatureFit::TemperatureFit() {
  for (int k = -16; k <= 8; ++k) t_.push_back(std::exp2(k / 4.0));
  sum_.assign(t_.size(), 0.0);
}

void TemperatureFit::add(const at::Tensor& logits, const at::Tensor& gt_xy) {
  const at::Tensor z3 = logits.dim() == 4 && logits.size(1) == 1 ? logits.squeeze(1) : logits;
  if (z3.dim() != 3)
    throw Error("metrics", "heat-map logits must be B x H x W or B x 1 x H x W, got " + shapeOf(logits));
  const int64_t b = z3.size(0), h = z3.size(1), w = z3.size(2);
  if (gt_xy.dim() != 2 || gt_xy.size(0) != b || gt_xy.size(1) != 2)
    throw Error("metrics", "ground truth must be " + std::to_string(b) + " x 2, got " + shapeOf(gt_xy));
  const at::Tensor gt = gt_xy.to(at::kCPU, at::kDouble).contiguous();
  const auto g = gt.accessor<double, 2>();
  std::vector<int64_t> rows, cells;
  for (int64_t i = 0; i < b; ++i) {
    const double gx = g[i][0], gy = g[i][1];
    if (!(gx >= 0 && gx < w && gy >= 0 && gy < h)) continue;
    rows.push_back(i);
    cells.push_back(static_cast<int64_t>(gy) * w + static_cast<int64_t>(gx));
  }
  if (rows.empty()) return;
  const auto dev = z3.device();
  const at::Tensor idx = at::tensor(rows, at::kLong).to(dev);
  const at::Tensor z = z3.to(at::kFloat).reshape({b, h * w}).index_select(0, idx);
  const at::Tensor z_gt = z.gather(1, at::tensor(cells, at::kLong).to(dev).unsqueeze(1)).squeeze(1);
  // -log softmax(z / T)[gt] = logsumexp(z / T) - z[gt] / T, summed over the batch for every T.
  std::vector<at::Tensor> nll;
  nll.reserve(t_.size());
  for (double t : t_) nll.push_back((at::logsumexp(z / t, 1) - z_gt / t).sum());
  const at::Tensor sums = at::stack(nll).to(at::kCPU, at::kDouble).contiguous();
  const double* s = sums.data_ptr<double>();
  for (std::size_t k = 0; k < t_.size(); ++k) sum_[k] += s[k];
  n_ += rows.size();
}

std::vector<double> TemperatureFit::meanNll() const {
  std::vector<double> m(sum_.size(), std::nan(""));
  if (n_ == 0) return m;
  for (std::size_t k = 0; k < m.size(); ++k) m[k] = sum_[k] / static_cast<double>(n_);
  return m;
}

double TemperatureFit::temperature() const {
  if (n_ == 0) return std::nan("");
  const std::vector<double> f = meanNll();
  const std::size_t k = static_cast<std::size_t>(std::min_element(f.begin(), f.end()) - f.begin());
  if (k == 0 || k + 1 == f.size()) return t_[k];
  // Vertex of the parabola through (log T, NLL) at k - 1, k, k + 1 (equal steps in log T).
  const double h = std::log(t_[k + 1] / t_[k]), curv = f[k - 1] - 2 * f[k] + f[k + 1];
  const double offset = curv > 0 ? 0.5 * h * (f[k - 1] - f[k + 1]) / curv : 0.0;
  return t_[k] * std::exp(std::clamp(offset, -h, h));
}

double orientationAccuracy(const at::Tensor& logits, const at::Tensor& labels) {
  if (logits.dim() != 2 || labels.dim() != 1 || labels.size(0) != logits.size(0))
    throw Error("metrics",
                "orientation logits must be B x K and labels B, got " + shapeOf(logits) + " and " + shapeOf(labels));
  if (logits.size(0) == 0) return 0.0;
  const at::Tensor lab = labels.to(at::kLong);
  if (lab.min().item<int64_t>() < 0 || lab.max().item<int64_t>() >= logits.size(1))
    throw Error("metrics", "orientation labels must lie in [0, " + std::to_string(logits.size(1)) + ")");
  return logits.argmax(1).eq(lab).to(at::kDouble).mean().item<double>();
}

}  // namespace cvml::train
