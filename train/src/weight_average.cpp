#include "cvml/train/weight_average.hpp"

#include <algorithm>
#include <set>

#include "cvml/common/error.hpp"

namespace cvml::train {

namespace {

// An archive key per tensor name: LibTorch's archives hold attributes of a TorchScript module,
// whose names may not contain '.' ("vgg_sat.conv1_1.weight" -> "vgg_sat__conv1_1__weight").
std::string archiveKey(const std::string& name) {
  std::string key;
  for (char ch : name) key += ch == '.' ? std::string("__") : std::string(1, ch);
  return key;
}

}  // namespace

WeightAverage::WeightAverage(torch::nn::Module& model, double decay) : decay_(decay) {
  if (!(decay > 0 && decay < 1)) throw Error("train", "the weight average's decay must be in (0, 1)");
  torch::NoGradGuard ng;
  std::set<std::string> keys;
  const auto add = [&](const std::string& name, const torch::Tensor& t) {
    if (!t.defined()) return;
    if (!keys.insert(archiveKey(name)).second)
      throw Error("train", "the weight average cannot name " + name + " apart from another tensor");
    names_.push_back(name);
    live_.push_back(t);
    shadow_.push_back(t.detach().clone());  // clone keeps the memory format (channels-last weights)
  };
  for (const auto& kv : model.named_parameters(true)) add(kv.key(), kv.value());
  for (const auto& kv : model.named_buffers(true)) add(kv.key(), kv.value());
}

double WeightAverage::decayAt(std::int64_t n) const {
  return std::min(decay_, (1.0 + static_cast<double>(n)) / (10.0 + static_cast<double>(n)));
}

void WeightAverage::update(std::int64_t n) {
  torch::NoGradGuard ng;
  const double d = decayAt(n);
  for (std::size_t i = 0; i < live_.size(); ++i) {
    if (torch::isFloatingType(live_[i].scalar_type()))
      shadow_[i].lerp_(live_[i].detach(), 1 - d);  // shadow + (1 - d) (w - shadow) = d shadow + (1 - d) w
    else
      shadow_[i].copy_(live_[i]);
  }
}

void WeightAverage::swap() {
  torch::NoGradGuard ng;
  for (std::size_t i = 0; i < live_.size(); ++i) {
    const torch::Tensor held = live_[i].detach().clone();
    live_[i].detach().copy_(shadow_[i]);
    shadow_[i].copy_(held);
  }
}

void WeightAverage::save(torch::serialize::OutputArchive& archive) const {
  for (std::size_t i = 0; i < names_.size(); ++i) archive.write(archiveKey(names_[i]), shadow_[i], true);
}

void WeightAverage::load(torch::serialize::InputArchive& archive, const std::string& what) {
  torch::NoGradGuard ng;
  for (std::size_t i = 0; i < names_.size(); ++i) {
    torch::Tensor t;
    if (!archive.try_read(archiveKey(names_[i]), t, true))
      throw Error("train", what + ": the weight average has no " + names_[i]);
    if (t.sizes() != shadow_[i].sizes() || t.scalar_type() != shadow_[i].scalar_type())
      throw Error("train", what + ": the weight average's " + names_[i] + " differs from the model's");
    shadow_[i].copy_(t);
  }
}

}  // namespace cvml::train
