#pragma once
// LibTorch pulls in glog, whose CHECK macro would replace Catch's: include LibTorch first, drop
// glog's CHECK, then Catch. Every torch test includes this instead of catch.hpp directly.
#include <torch/torch.h>
#undef CHECK
#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <vector>

namespace cvml::test {
// A state dict file as written by train::saveStateDict (a pickled dict of name -> tensor), read
// back as stored: the tests look at the tensors themselves (values, layout), not a model.
inline c10::Dict<std::string, at::Tensor> readWeights(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  const std::vector<char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  c10::Dict<std::string, at::Tensor> out;
  for (const auto& kv : torch::pickle_load(bytes).toGenericDict())
    out.insert(kv.key().toStringRef(), kv.value().toTensor());
  return out;
}
}  // namespace cvml::test
