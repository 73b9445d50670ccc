// WeightAverage (train.ema_decay) against closed forms: the warm-up of its decay, the average of a
// weight held constant after a jump, BatchNorm buffers, the swap, the archive round trip.
#include <cmath>

#include "cvml/common/error.hpp"
#include "cvml/train/weight_average.hpp"
#include "torch_catch.hpp"

using cvml::train::WeightAverage;

namespace {

// A weight, a conv layer kept channels-last (as the trainer keeps the networks on CPU) and a
// BatchNorm with running statistics and its integer counter.
struct ToyImpl : torch::nn::Module {
  ToyImpl() {
    w = register_parameter("w", torch::full({3}, 3.0));
    conv = register_module("conv", torch::nn::Conv2d(torch::nn::Conv2dOptions(2, 4, 3)));
    bn = register_module("bn", torch::nn::BatchNorm2d(4));
    torch::NoGradGuard ng;
    conv->weight.set_data(conv->weight.contiguous(torch::MemoryFormat::ChannelsLast));
  }
  torch::Tensor w;
  torch::nn::Conv2d conv{nullptr};
  torch::nn::BatchNorm2d bn{nullptr};
};
TORCH_MODULE(Toy);

void setAll(Toy& m, double value) {
  torch::NoGradGuard ng;
  m->w.fill_(value);
  m->conv->weight.fill_(value);
  m->bn->running_var.fill_(value);
}

}  // namespace

TEST_CASE("weight average: the decay warms up as (1 + n) / (10 + n) to d") {
  Toy m;
  const WeightAverage a(*m, 0.9);
  CHECK(a.decayAt(0) == Approx(0.1).epsilon(1e-15));
  CHECK(a.decayAt(8) == Approx(0.5).epsilon(1e-15));
  CHECK(a.decayAt(79) == Approx(80.0 / 89).epsilon(1e-15));  // below d up to (10 d - 1) / (1 - d) = 80
  CHECK(a.decayAt(80) == 0.9);
  CHECK(a.decayAt(100000) == 0.9);
  CHECK_THROWS_AS(WeightAverage(*m, 0.0), cvml::Error);
  CHECK_THROWS_AS(WeightAverage(*m, 1.0), cvml::Error);
}

TEST_CASE("weight average: a weight held at c after starting at s0 averages to c + (s0 - c) prod d_n") {
  Toy m;
  setAll(m, 3.0);  // s0 = 3, the average's start
  WeightAverage a(*m, 0.99);
  setAll(m, 1.0);  // then held at c = 1
  torch::NoGradGuard ng;
  torch::Tensor counter = m->bn->num_batches_tracked;
  double prod = 1;
  for (std::int64_t n = 0; n < 300; ++n) {
    counter.fill_(n + 1);
    a.update(n);
    prod *= std::min(0.99, (1.0 + n) / (10.0 + n));
    if (n == 4 || n == 299) {
      INFO("after " << n + 1 << " updates");
      const double want = 1 + 2 * prod;
      a.swap();  // the model holds the average
      CHECK(m->w[0].item<double>() == Approx(want).epsilon(1e-5));
      CHECK(m->conv->weight.max().item<double>() == Approx(want).epsilon(1e-5));
      CHECK(m->conv->weight.min().item<double>() == Approx(want).epsilon(1e-5));
      CHECK(m->bn->running_var[2].item<double>() == Approx(want).epsilon(1e-5));  // buffers are averaged too
      CHECK(m->bn->num_batches_tracked.item<std::int64_t>() == n + 1);            // integer buffers copied
      a.swap();                                                                   // the raw weights again
      CHECK(m->w[0].item<double>() == 1.0);
    }
  }
  // Five updates: 0.1 0.1818 0.25 0.3077 0.3571 -> prod = 5.1e-4; 300: well below 0.99^220 ~ 0.11.
  CHECK(prod < 0.11);
}

TEST_CASE("weight average: swap exchanges the values, keeps the layout, and a second swap restores bit for bit") {
  torch::manual_seed(3);
  Toy m;
  WeightAverage a(*m, 0.5);
  const torch::Tensor raw_conv = m->conv->weight.detach().clone(), raw_bias = m->conv->bias.detach().clone();
  {
    torch::NoGradGuard ng;
    m->conv->weight.add_(torch::randn_like(m->conv->weight));
  }
  const torch::Tensor stepped = m->conv->weight.detach().clone();
  a.update(100);  // d = 0.5: the average is half way between the start and the stepped weight
  a.swap();
  CHECK(torch::allclose(m->conv->weight, (raw_conv + stepped) / 2, 1e-6, 1e-7));
  CHECK(torch::equal(m->conv->bias, raw_bias));
  CHECK(m->conv->weight.is_contiguous(torch::MemoryFormat::ChannelsLast));
  a.swap();
  CHECK(torch::equal(m->conv->weight, stepped));
  CHECK(m->conv->weight.is_contiguous(torch::MemoryFormat::ChannelsLast));
}

TEST_CASE("weight average: an archive round trip restores the average, a foreign archive is one clear error") {
  torch::manual_seed(4);
  Toy m;
  WeightAverage a(*m, 0.9);
  setAll(m, -2.0);
  a.update(0);
  torch::serialize::OutputArchive out;
  a.save(out);
  std::ostringstream bytes;
  out.save_to(bytes);

  setAll(m, 5.0);
  WeightAverage b(*m, 0.9);  // starts at 5
  std::istringstream in_bytes(bytes.str());
  torch::serialize::InputArchive in;
  in.load_from(in_bytes);
  b.load(in, "ckpt.pt");
  a.swap();
  const torch::Tensor want = m->w.detach().clone();
  a.swap();
  b.swap();
  CHECK(torch::equal(m->w, want));
  CHECK(m->w[0].item<double>() == Approx(0.1 * 3 + 0.9 * -2.0).epsilon(1e-6));  // d_0 = 0.1 from the start, 3

  // Another module's archive: the first missing tensor is named, with the file.
  torch::nn::Linear other(2, 2);
  WeightAverage c(*other, 0.9);
  torch::serialize::OutputArchive out2;
  c.save(out2);
  std::ostringstream bytes2;
  out2.save_to(bytes2);
  std::istringstream in_bytes2(bytes2.str());
  torch::serialize::InputArchive in2;
  in2.load_from(in_bytes2);
  try {
    b.load(in2, "ckpt.pt");
    FAIL("no error");
  } catch (const cvml::Error& e) {
    CHECK_THAT(e.what(), Catch::Contains("ckpt.pt: the weight average has no w"));
  }
}
