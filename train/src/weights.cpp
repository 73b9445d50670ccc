#include "cvml/train/weights.hpp"

#include <fstream>
#include <iterator>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"

namespace fs = std::filesystem;

namespace cvml::train {

namespace {

std::string shapeText(const at::Tensor& t) {
  std::string s = "[";
  for (std::int64_t i = 0; i < t.dim(); ++i) s += (i ? ", " : "") + std::to_string(t.size(i));
  return s + "]";
}

void copyInto(const at::Tensor& dst, const at::Tensor& src, const fs::path& path, const std::string& key) {
  if (dst.sizes() != src.sizes())
    throw Error("train",
                path.string() + ": " + key + " has shape " + shapeText(src) + ", the model expects " + shapeText(dst));
  torch::NoGradGuard ng;
  dst.copy_(src);
}

}  // namespace

c10::Dict<std::string, at::Tensor> readStateDict(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error("train", path.string() + ": cannot read the weights file");
  const std::vector<char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  c10::IValue v;
  try {
    v = torch::pickle_load(bytes);
  } catch (const std::exception& e) {
    std::string what = e.what();
    throw Error("train", path.string() + ": not a PyTorch state dict (" + what.substr(0, what.find('\n')) + ")");
  }
  if (!v.isGenericDict()) throw Error("train", path.string() + ": not a state dict (a dict of name -> tensor)");
  c10::Dict<std::string, at::Tensor> out;
  for (const auto& kv : v.toGenericDict()) {
    if (!kv.key().isString() || !kv.value().isTensor())
      throw Error("train", path.string() + ": not a state dict (a dict of name -> tensor)");
    out.insert(kv.key().toStringRef(), kv.value().toTensor());
  }
  return out;
}

void loadImageNetVgg16(const fs::path& pth, Vgg16& ground, Vgg16& satellite) {
  const auto dict = readStateDict(pth);
  const auto& idx = Vgg16Impl::torchvisionIndices();
  for (std::size_t i = 0; i < idx.size(); ++i)
    for (const char* part : {"weight", "bias"}) {
      const std::string key = "features." + std::to_string(idx[i]) + "." + part;
      if (!dict.contains(key))
        throw Error("train", pth.string() + ": no " + key + " (not a torchvision VGG16 state dict)");
      const at::Tensor src = dict.at(key);
      for (Vgg16* v : {&ground, &satellite}) {
        auto& conv = (*v)->convs[i];
        copyInto(std::string(part) == "weight" ? conv->weight : conv->bias, src, pth, key);
      }
    }
}

void saveStateDict(const torch::nn::Module& module, const fs::path& path) {
  c10::Dict<std::string, at::Tensor> dict;
  for (const auto& p : module.named_parameters())
    dict.insert(p.key(), p.value().detach().clone(torch::MemoryFormat::Contiguous));
  for (const auto& b : module.named_buffers())
    dict.insert(b.key(), b.value().detach().clone(torch::MemoryFormat::Contiguous));
  const std::vector<char> bytes = torch::pickle_save(c10::IValue(dict));
  writeFileAtomic(path, std::string(bytes.begin(), bytes.end()), true, "train");
}

void loadStateDict(torch::nn::Module& module, const fs::path& path) {
  const auto dict = readStateDict(path);
  std::size_t used = 0;
  for (auto& p : module.named_parameters()) {
    if (!dict.contains(p.key()))
      throw Error("train", path.string() + ": no " + p.key() + " (weights of another model?)");
    copyInto(p.value(), dict.at(p.key()), path, p.key());
    ++used;
  }
  for (auto& b : module.named_buffers()) {
    if (!dict.contains(b.key())) throw Error("train", path.string() + ": no " + b.key());
    copyInto(b.value(), dict.at(b.key()), path, b.key());
    ++used;
  }
  if (used != dict.size())
    throw Error("train", path.string() + ": holds " + std::to_string(dict.size() - used) +
                             " tensors the model does not have (weights of another model?)");
}

}  // namespace cvml::train
