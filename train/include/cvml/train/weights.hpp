#pragma once
// Weights in and out.
//
// In: torchvision's ImageNet VGG16 state dict (vgg16-397923af.pth, keys "features.N.weight" and
//   "features.N.bias" for the 13 convs, N = 0, 2, 5, ..., 28; the classifier is ignored), copied into
//   BOTH encoders of a network (they are not shared, so they diverge in training).
// Out: a state dict -- a dict of parameter name -> tensor, written with torch::pickle_save in the
//   zip format Python's torch.load reads. Names are the module's own ("vgg_ground.conv1_1.weight",
//   "safa_sat.w1", "stage0_up.weight", ...; see model.hpp); buffers are included.

#include <torch/torch.h>

#include <filesystem>

#include "cvml/train/model.hpp"

namespace cvml::train {

// Throws cvml::Error("train", "<file>: ...") for an unreadable file, a missing key or a tensor whose
// shape differs from the model's (e.g. a width multiplier != 1).
void loadImageNetVgg16(const std::filesystem::path& pth, Vgg16& ground, Vgg16& satellite);

// The file's dict of name -> tensor as stored (layout included); throws cvml::Error("train",
// "<file>: ...") for an unreadable file or one that is not such a dict.
c10::Dict<std::string, at::Tensor> readStateDict(const std::filesystem::path& path);

// Written atomically (temporary name + rename).
void saveStateDict(const torch::nn::Module& module, const std::filesystem::path& path);
// Every parameter and buffer of `module` must be in the file with its shape (extra keys are errors too).
void loadStateDict(torch::nn::Module& module, const std::filesystem::path& path);

}  // namespace cvml::train
