#include "cvml/train/torch_batch.hpp"

#include <dlfcn.h>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"

namespace cvml::train {

const at::Tensor& TorchBatch::operator[](const std::string& name) const {
  const auto it = fields.find(name);
  if (it == fields.end()) throw Error("train", "batch has no field '" + name + "'");
  return it->second;
}

namespace {
at::ScalarType scalarType(loader::DType t) {
  switch (t) {
    case loader::DType::kUInt8:
      return at::kByte;
    case loader::DType::kFloat32:
      return at::kFloat;
    case loader::DType::kInt64:
      return at::kLong;
  }
  throw Error("train", "unknown loader dtype");
}
}  // namespace

TorchBatch toTorch(const loader::Batch& batch) {
  TorchBatch out;
  out.epoch = batch.epoch;
  out.index = batch.index;
  const std::shared_ptr<void> lease = batch.lease;
  for (std::size_t f = 0; f < batch.fields->size(); ++f) {
    const loader::FieldSpec& spec = (*batch.fields)[f];
    std::vector<std::int64_t> sizes{batch.size};
    sizes.insert(sizes.end(), spec.shape.begin(), spec.shape.end());
    out.fields.emplace(spec.name, at::from_blob(
                                      batch.data[f], sizes, [lease](void*) {},
                                      at::TensorOptions().dtype(scalarType(spec.dtype)).device(at::kCPU)));
  }
  return out;
}

at::Tensor normaliseImages(const at::Tensor& images, loader::Normalization n) {
  if (images.scalar_type() == at::kFloat) {
    if (images.dim() != 4 || images.size(1) != 3)
      throw Error("train", "normaliseImages: expected float32 [B, 3, H, W] images");
    return images;
  }
  if (images.scalar_type() != at::kByte || images.dim() != 4 || images.size(3) != 3)
    throw Error("train", "normaliseImages: expected uint8 [B, H, W, 3] images");
  const loader::NormCoefficients c = normCoefficients(n);
  const auto opts = at::TensorOptions().dtype(at::kFloat);
  const at::Tensor order = at::tensor(std::vector<std::int64_t>{c.order[0], c.order[1], c.order[2]}, at::kLong);
  const at::Tensor scale = at::tensor(std::vector<float>(c.scale.begin(), c.scale.end()), opts).view({1, 3, 1, 1});
  const at::Tensor offset = at::tensor(std::vector<float>(c.offset.begin(), c.offset.end()), opts).view({1, 3, 1, 1});
  // [B, H, W, 3] -> [B, 3, H, W] in the output channel order, then one fused multiply-add.
  const at::Tensor chw = images.permute({0, 3, 1, 2}).index_select(1, order).to(at::kFloat);
  return at::addcmul(offset, chw, scale).contiguous();
}

bool pinLoaderMemory(const loader::Loader& loader) {
  using Register = int (*)(void*, std::size_t, unsigned int);
  void* lib = dlopen("libcudart.so", RTLD_NOW | RTLD_GLOBAL);
  if (!lib) lib = dlopen("libcudart.so.12", RTLD_NOW | RTLD_GLOBAL);
  if (!lib) lib = dlopen("libcudart.so.11.0", RTLD_NOW | RTLD_GLOBAL);
  if (!lib) return false;
  const auto reg = reinterpret_cast<Register>(dlsym(lib, "cudaHostRegister"));
  if (!reg) return false;
  auto* begin = const_cast<std::uint8_t*>(loader.regionBegin());
  const int rc = reg(begin, static_cast<std::size_t>(loader.regionEnd() - loader.regionBegin()), 0);
  if (rc != 0) {
    log::warn("train: cudaHostRegister of the loader's slots failed (CUDA error {}); copies stay pageable", rc);
    return false;
  }
  return true;
}

at::Tensor heatmapTargets(const at::Tensor& camera_px, std::int64_t size, double sigma_px) {
  if (camera_px.dim() != 2 || camera_px.size(1) != 2 || size < 1 || !(sigma_px > 0))
    throw Error("train", "heatmapTargets: cameras must be [B, 2], the size >= 1 and sigma > 0");
  const at::Tensor cam = camera_px.to(at::kDouble).contiguous();
  if (!at::isfinite(cam).all().item<bool>()) throw Error("train", "heatmapTargets: a camera is not finite");
  const std::int64_t B = cam.size(0);
  at::Tensor out = at::empty({B, size, size}, at::kFloat);
  const double* xy = cam.data_ptr<double>();
  for (std::int64_t b = 0; b < B; ++b)
    loader::gaussianTarget(out[b].data_ptr<float>(), static_cast<int>(size), xy[2 * b], xy[2 * b + 1], sigma_px);
  return out;
}

}  // namespace cvml::train
