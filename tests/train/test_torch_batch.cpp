// The loader's LibTorch adapter: tensors view the shared slots (zero copy), keep them leased, and
// the trainer-side normalisation equals the workers' float32 storage.
#include <array>
#include <cmath>
#include <vector>

#include "cvml/common/error.hpp"
#include "cvml/loader/datasets.hpp"
#include "cvml/loader/loader.hpp"
#include "cvml/train/torch_batch.hpp"
#include "torch_catch.hpp"

using namespace cvml;
using namespace cvml::loader;

namespace {
// A 6 x 5 RGB image whose bytes come from the sample's stream, stored as `fmt` asks.
class ImageDataset : public Dataset {
 public:
  explicit ImageDataset(ImageFormat fmt) : fmt_(fmt) {}
  std::size_t size() const override { return 32; }
  std::vector<FieldSpec> fields() const override {
    return {{"image", imageDType(fmt_), imageShape(5, 6, fmt_)}, {"index", DType::kInt64, {1}}};
  }
  void sample(const SampleContext& ctx, const SampleOut& out) override {
    Pcg32 rng = ctx.rng();
    std::uint8_t rgb[6 * 5 * 3];
    for (auto& v : rgb) v = static_cast<std::uint8_t>(rng.uniformInt(256));
    storeImage(rgb, 5, 6, fmt_, out.field[0]);
    out.as<std::int64_t>(1)[0] = static_cast<std::int64_t>(ctx.index);
  }

 private:
  ImageFormat fmt_;
};
}  // namespace

TEST_CASE("torch adapter: batch tensors are views of the shared slots and hold them until released") {
  LoaderOptions o;
  o.workers = 1;
  o.batch_size = 4;
  o.prefetch = 1;
  o.extra_slots = 1;  // two slots
  Loader l(std::make_shared<ImageDataset>(ImageFormat{Storage::kUInt8, Normalization::kImageNet}), o);
  std::vector<train::TorchBatch> held;
  for (int i = 0; i < 2; ++i) {
    auto b = l.next();
    REQUIRE(b);
    train::TorchBatch t = train::toTorch(*b);
    const at::Tensor& img = t["image"];
    CHECK(img.sizes().vec() == std::vector<std::int64_t>{4, 6, 5, 3});
    CHECK(img.scalar_type() == at::kByte);
    const auto* p = static_cast<const std::uint8_t*>(img.data_ptr());
    CHECK(p >= l.regionBegin());
    CHECK(p + img.numel() <= l.regionEnd());
    CHECK(p == static_cast<const std::uint8_t*>(b->data[0]));  // no copy
    CHECK(t["index"].index({0}).item<std::int64_t>() == b->samples[0]);
    held.push_back(std::move(t));
  }
  // Only the tensors hold the slots now (the Batch objects are gone): the loader must wait for them.
  CHECK_THROWS_WITH(l.next(), Catch::Contains("batch slots are held by the caller"));
  at::Tensor keep = held[0]["image"].slice(0, 1, 2);  // a view keeps its slot too
  held.clear();
  l.start({0, 2});
  CHECK(l.next());  // one slot came back
  keep.reset();
  CHECK(l.next());
}

TEST_CASE("torch adapter: trainer-side normalisation of uint8 equals the workers' float32 storage") {
  for (Normalization n : {Normalization::kImageNet, Normalization::kCaffeBgr}) {
    LoaderOptions o;
    o.workers = 0;
    o.batch_size = 8;
    Loader u8(std::make_shared<ImageDataset>(ImageFormat{Storage::kUInt8, n}), o);
    Loader f32(std::make_shared<ImageDataset>(ImageFormat{Storage::kFloat32, n}), o);
    const auto a = train::toTorch(*u8.next()), b = train::toTorch(*f32.next());
    const at::Tensor x = train::normaliseImages(a["image"], n);
    CHECK(x.sizes().vec() == std::vector<std::int64_t>{8, 3, 6, 5});
    CHECK(x.is_contiguous());
    CHECK(at::allclose(x, b["image"], 1e-5, 1e-5));
    CHECK(train::normaliseImages(b["image"], n).data_ptr() == b["image"].data_ptr());
  }
  CHECK_THROWS_AS(train::normaliseImages(at::zeros({2, 3}), Normalization::kImageNet), Error);
  CHECK_THROWS_WITH(train::normaliseImages(at::zeros({2, 4, 4, 1}, at::kByte), Normalization::kImageNet),
                    Catch::Contains("expected uint8 [B, H, W, 3]"));
}

TEST_CASE("heatmapTargets: each row the loader's Gaussian target of its camera") {
  // Cameras inside cells, on a cell border, on the map's corner and off the map (a semi-positive's),
  // at the sigmas a run uses: row b is loader::gaussianTarget of camera b (x, then y), cell by cell.
  const std::vector<std::array<double, 2>> cams = {{3.3, 9.7}, {8.0, 8.0}, {0.0, 0.0}, {15.9, 0.2}, {-3.5, 20.25}};
  torch::Tensor cam = torch::empty({static_cast<std::int64_t>(cams.size()), 2}, torch::kFloat);
  for (std::size_t b = 0; b < cams.size(); ++b) {
    cam[static_cast<std::int64_t>(b)][0] = cams[b][0];
    cam[static_cast<std::int64_t>(b)][1] = cams[b][1];
  }
  for (const double sigma : {0.3, 0.5, 1.0, 4.0}) {
    INFO("sigma " << sigma);
    const torch::Tensor t = train::heatmapTargets(cam, 16, sigma);
    REQUIRE(t.sizes() == torch::IntArrayRef({5, 16, 16}));
    CHECK(t.scalar_type() == torch::kFloat);
    for (std::size_t b = 0; b < cams.size(); ++b) {
      INFO("camera " << cams[b][0] << ", " << cams[b][1]);
      torch::Tensor ref = torch::empty({16, 16}, torch::kFloat);
      cvml::loader::gaussianTarget(ref.data_ptr<float>(), 16, cams[b][0], cams[b][1], sigma);
      CHECK((t[static_cast<std::int64_t>(b)] - ref).abs().max().item<double>() < 1e-6);
      CHECK(t[static_cast<std::int64_t>(b)].sum().item<double>() == Approx(1.0).epsilon(1e-5));
    }
  }
  // Closed form: (8, 8) lies on the corner of four cells, which share the peak; at sigma = 0.5 the
  // next cells along an axis (1.5 px away against 0.5) get exp(-(1.5^2 - 0.5^2) / 0.5) = e^-4 of it.
  const torch::Tensor t = train::heatmapTargets(cam, 16, 0.5);
  CHECK(t[1][7][7].item<double>() == Approx(t[1][8][8].item<double>()));
  CHECK(t[1][7][8].item<double>() == Approx(t[1][8][7].item<double>()));
  CHECK(t[1][7][9].item<double>() / t[1][7][8].item<double>() == Approx(std::exp(-4.0)).epsilon(1e-5));
  CHECK_THROWS_WITH(train::heatmapTargets(cam, 16, 0), Catch::Contains("sigma > 0"));
  CHECK_THROWS_WITH(train::heatmapTargets(cam.narrow(1, 0, 1), 16, 1), Catch::Contains("[B, 2]"));
  cam[0][0] = std::nan("");
  CHECK_THROWS_WITH(train::heatmapTargets(cam, 16, 1), Catch::Contains("not finite"));
}
