#pragma once
// The loader's LibTorch adapter: a loader::Batch as tensors that VIEW its shared-memory slot
// (at::from_blob, no copy after the worker wrote the sample). Each tensor's deleter holds the
// batch's lease, so the slot returns to the loader only when the last tensor (or view of one) is
// gone. Shapes: [batch, field shape...] with the field's dtype (uint8, float32, int64).

#include <ATen/ATen.h>

#include <map>
#include <string>

#include "cvml/loader/datasets.hpp"
#include "cvml/loader/loader.hpp"

namespace cvml::train {

struct TorchBatch {
  std::uint64_t epoch = 0, index = 0;
  std::map<std::string, at::Tensor> fields;
  const at::Tensor& operator[](const std::string& name) const;  // throws cvml::Error for an unknown name
};

// Zero-copy views of every field.
TorchBatch toTorch(const loader::Batch& batch);

// Trainer-side normalisation of uint8 images ([B, H, W, 3] RGB, as the loader's kUInt8 storage):
// float32 [B, 3, H, W] with loader::normCoefficients(n) -- the same values the workers write with
// kFloat32 storage. A float32 [B, 3, H, W] input is returned unchanged.
at::Tensor normaliseImages(const at::Tensor& images, loader::Normalization n);

// The heat-map targets [B, L, L] (float32, each sums to 1) of cameras camera_px [B, 2] (x, y in
// the L x L map's pixel-corner frame: cell (i, j) spans x in [j, j + 1), y in [i, i + 1)): each
// row the loader's own target (loader::gaussianTarget: exp(-d^2 / 2 sigma^2) from the camera to
// each cell's centre, normalised, safe for a narrow sigma or a camera off the map), for a sigma
// that changes during training (train.target_sigma_final_px). sigma > 0; cameras finite.
at::Tensor heatmapTargets(const at::Tensor& camera_px, std::int64_t size, double sigma_px);

// Page-locks the loader's slot region for fast host-to-device copies when this LibTorch has CUDA
// (through the CUDA runtime's cudaHostRegister, found at run time); false when there is no CUDA.
bool pinLoaderMemory(const loader::Loader& loader);

}  // namespace cvml::train
