#pragma once
// What the shared-memory loader loads: a dataset of fixed-shape samples made of typed fields.
//
// A Dataset lives in three moments (see loader.hpp for the processes):
//  1. construction, in the parent BEFORE the loader forks its workers: plain C++ only (read lists,
//     options). No GDAL/PROJ/OpenImageIO handle and no thread may exist yet -- they would be
//     inherited, half-copied, by every worker.
//  2. prepare(), in the parent once the workers exist: build whatever every worker reads (e.g. the
//     decoded and prefiltered mosaic) into the SharedBlob, which all processes map read-only.
//  3. attach() then sample(), in each worker (or in the parent with workers = 0): open this
//     process's own handles, then fill samples.
// sample() must be a pure function of (index, epoch, the dataset's options and files, the loader
// seed): the loader's batches are then byte-identical for any number of workers.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "cvml/common/prng.hpp"

namespace cvml::loader {

enum class DType { kUInt8, kFloat32, kInt64 };
std::size_t dtypeBytes(DType t);
const char* dtypeName(DType t);

// One field of a sample; a batch holds it as one contiguous array [batch, shape...] (row-major).
struct FieldSpec {
  std::string name;
  DType dtype = DType::kFloat32;
  std::vector<std::int64_t> shape;  // per sample
  std::size_t elements() const;
  std::size_t bytes() const { return elements() * dtypeBytes(dtype); }
};

// Where sample() writes: one pointer per field (in fields() order) into a shared slot.
struct SampleOut {
  std::vector<void*> field;
  template <typename T>
  T* as(std::size_t i) const {
    return static_cast<T*>(field[i]);
  }
};

// What sample() may depend on besides its dataset.
struct SampleContext {
  std::size_t index = 0;  // sample index in [0, size())
  std::uint64_t epoch = 0;
  std::uint64_t seed = 0;  // the loader's seed
  // Pcg32::forKey(mix(seed, epoch), index): the sample's own random stream.
  Pcg32 rng() const;
};

// Memory shared by the parent and every worker: the parent sizes and fills it in prepare(); the
// workers see it read-only in attach(). Backed by an anonymous memfd (nothing to clean up).
class SharedBlob {
 public:
  virtual ~SharedBlob() = default;
  // Allocates `bytes` (once; reserved up front, so a lack of memory is an error here, not a
  // SIGBUS later) and returns the writable mapping.
  virtual std::uint8_t* allocate(std::size_t bytes) = 0;
};

class Dataset {
 public:
  virtual ~Dataset() = default;
  virtual std::size_t size() const = 0;
  virtual std::vector<FieldSpec> fields() const = 0;
  virtual void prepare(SharedBlob& /*shared*/) {}
  // `shared` is nullptr when prepare() allocated nothing.
  virtual void attach(const std::uint8_t* /*shared*/, std::size_t /*bytes*/) {}
  // Fills one sample. Throws cvml::Error naming the file on bad input (the loader forwards it,
  // or with skip_bad substitutes another sample and counts it).
  virtual void sample(const SampleContext& ctx, const SampleOut& out) = 0;
};

// A view of some samples of another dataset, in the order given (e.g. cvml-eval re-running its
// best, median and worst cases). Sample i of the subset is sample indices[i] of the base, with the
// base's own index in its context, so it is byte-identical to what the base gives at that index.
class SubsetDataset : public Dataset {
 public:
  SubsetDataset(std::shared_ptr<Dataset> base, std::vector<std::size_t> indices);  // throws for an index out of range
  std::size_t size() const override { return indices_.size(); }
  std::vector<FieldSpec> fields() const override { return base_->fields(); }
  void prepare(SharedBlob& shared) override { base_->prepare(shared); }
  void attach(const std::uint8_t* shared, std::size_t bytes) override { base_->attach(shared, bytes); }
  void sample(const SampleContext& ctx, const SampleOut& out) override;

 private:
  std::shared_ptr<Dataset> base_;
  std::vector<std::size_t> indices_;
};

}  // namespace cvml::loader
