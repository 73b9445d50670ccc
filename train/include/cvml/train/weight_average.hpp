#pragma once
// An exponential moving average of a module's weights (Polyak averaging; train.ema_decay): a
// shadow copy updated after every optimiser step n = 0, 1, 2, ... (n = the steps taken before it) as
//   w_avg <- d_n * w_avg + (1 - d_n) * w,      d_n = min(d, (1 + n) / (10 + n))
// (TensorFlow's ExponentialMovingAverage with num_updates: the first steps follow the weights
// closely, d_0 = 0.1, so the average is not anchored at the random initialisation; from
// n = (10 d - 1) / (1 - d) on, d_n = d, an average over the last ~1 / (1 - d) steps).
// It covers every parameter and every floating-point buffer (BatchNorm's running mean and
// variance, averaged like the weights); integer buffers (num_batches_tracked) are copied. The
// trainer validates and saves the average (best_weights.pt, last_weights.pt) and steps the raw
// weights; checkpoints carry both, so a resumed run's average is bit-identical.

#include <torch/torch.h>

#include <cstdint>
#include <string>
#include <vector>

namespace cvml::train {

class WeightAverage {
 public:
  // The shadow starts as a copy of `model`'s current values. 0 < decay < 1. `model` must outlive
  // this object and keep its tensors (the average holds references to them).
  WeightAverage(torch::nn::Module& model, double decay);

  // d_n, the decay of update n (n >= 0: the number of updates before this one).
  double decayAt(std::int64_t n) const;
  // One update after optimiser step n (n = the steps taken before it, 0 for the first).
  void update(std::int64_t n);
  // Exchanges the values of the model's tensors and the shadow's (shapes and memory formats are
  // kept): after one call the model holds the average, after a second its own weights again, bit
  // for bit.
  void swap();

  // The shadow as a LibTorch archive of named tensors (the module's parameter and buffer names).
  void save(torch::serialize::OutputArchive& archive) const;
  // Reads what save() wrote; throws cvml::Error("train", ...) naming `what` (the file) when a
  // tensor is missing or its shape differs.
  void load(torch::serialize::InputArchive& archive, const std::string& what);

 private:
  double decay_;
  std::vector<std::string> names_;
  std::vector<torch::Tensor> live_;    // the module's parameters and buffers (shared storage)
  std::vector<torch::Tensor> shadow_;  // their averages, one per entry of live_
};

}  // namespace cvml::train
