// The paper's network and the CVR baseline: parameter count, shapes of every variant, the losses
// against finite differences and hand-made targets.
#include <ATen/autocast_mode.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <set>

#include "cvml/common/error.hpp"
#include "cvml/loader/datasets.hpp"
#include "cvml/train/losses.hpp"
#include "cvml/train/model.hpp"
#include "cvml/train/weights.hpp"
#include "torch_catch.hpp"

using namespace cvml;
using namespace cvml::train;

namespace {
ModelOptions small(int L, int N, Fusion f) {
  ModelOptions o;
  o.satellite_size = L;
  o.cells = N;
  o.ground_height = 64;
  o.ground_width = 128;
  o.fusion = f;
  o.width = 1.0 / 16;
  o.decoder_floor = 4;
  return o;
}
// Parameters of an 8-head SAFA over q positions (w1, b1, w2, b2; hidden width q / 2, at least 1).
std::int64_t safaParameters(std::int64_t q) {
  const std::int64_t hidden = std::max<std::int64_t>(1, q / 2);
  return 8 * (2 * hidden * q + hidden + q);
}
}  // namespace

TEST_CASE("model: 79,696,881 parameters at L = 512, N = 8, ground 320 x 640 (the paper's configuration)") {
  torch::manual_seed(0);
  CrossViewNet net(ModelOptions{});
  CHECK(parameterCount(*net) == 79696881);
  CHECK(net->stages.size() == 6);
  // The documented widths: first stage 4097 -> 1024 -> 512 -> 512, last 16 (+64) -> 16 -> 1.
  CHECK(net->stages[0].up->options.in_channels() == 4097);
  CHECK(net->stages[0].up->options.out_channels() == 1024);
  CHECK(net->stages[1].conv1->options.in_channels() == 256 + 512);
  CHECK(net->stages[5].conv1->options.in_channels() == 16 + 64);
  CHECK(net->stages[5].conv2->options.out_channels() == 1);
  CHECK(net->safa_ground->w1.sizes().vec() == std::vector<std::int64_t>{8, 100, 200});
  CHECK(net->safa_sat->w1.sizes().vec() == std::vector<std::int64_t>{8, 8, 16});
}

TEST_CASE("model: output shapes for every N and fusion variant") {
  torch::manual_seed(1);
  const auto ground = torch::randn({2, 3, 64, 128});
  for (int N : {1, 2, 4, 8, 16})
    for (Fusion f : {Fusion::kSM, Fusion::kM, Fusion::kSG, Fusion::kSMG}) {
      INFO("N = " << N << ", fusion " << fusionName(f));
      CrossViewNet net(small(256, N, f));
      net->eval();
      torch::NoGradGuard ng;
      const auto out = net->forward(ground, torch::randn({2, 3, 256, 256}));
      CHECK(out.logits.sizes().vec() == std::vector<std::int64_t>{2, 256, 256});
      CHECK(out.matching.sizes().vec() == std::vector<std::int64_t>{2, N, N});
      CHECK(out.matching.abs().max().item<float>() <= 1.0f + 1e-5f);  // cosine similarities
      CHECK(static_cast<int>(net->stages.size()) == static_cast<int>(std::log2(256 / N)));
    }
  CvrNet cvr(small(256, 8, Fusion::kSM));
  cvr->eval();
  torch::NoGradGuard ng;
  CHECK(cvr->forward(ground, torch::randn({2, 3, 256, 256})).sizes().vec() == std::vector<std::int64_t>{2, 2});
  CHECK_THROWS_WITH(CrossViewNet(small(256, 3, Fusion::kSM)), Catch::StartsWith("train: cells (N) must be"));
  CrossViewNet net(small(256, 8, Fusion::kSM));
  CHECK_THROWS_WITH(net->forward(ground, torch::randn({2, 3, 128, 128})),
                    Catch::StartsWith("train: input sizes differ"));
}

TEST_CASE("model: output_subpixels k gives a k L x k L map, channel a k + b of a position its cell (a, b)") {
  torch::manual_seed(2);
  const auto ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 64, 64});
  for (int k : {2, 4}) {
    INFO("k = " << k);
    ModelOptions o = small(64, 4, Fusion::kSMG);
    o.output_subpixels = k;
    CrossViewNet net(o);
    net->eval();
    // The last conv outputs k * k channels; with its weights zero each channel is its bias, so the map
    // shows where every channel lands: cell (k i + a, k j + b) holds channel a k + b.
    auto& last = net->stages.back().conv2;
    REQUIRE(last->weight.size(0) == k * k);
    torch::NoGradGuard ng;
    last->weight.zero_();
    for (int ch = 0; ch < k * k; ++ch) last->bias[ch] = static_cast<float>(ch);
    const torch::Tensor logits = net->forward(ground, sat).logits;
    REQUIRE(logits.sizes().vec() == std::vector<std::int64_t>{2, 64 * k, 64 * k});
    const auto z = logits.accessor<float, 3>();
    bool layout = true;
    for (int b = 0; b < 2; ++b)
      for (int y = 0; y < 64 * k; ++y)
        for (int x = 0; x < 64 * k; ++x) layout = layout && z[b][y][x] == static_cast<float>((y % k) * k + x % k);
    CHECK(layout);
  }
  // Everything before the last conv is the k = 1 network's: with its weights copied in, and its last
  // conv's first filter as the k = 1 network's one filter, the cells (2 i, 2 j) of channel 0 are the
  // k = 1 network's logits.
  ModelOptions o1 = small(64, 4, Fusion::kSMG), o2 = o1;
  o2.output_subpixels = 2;
  torch::manual_seed(5);
  CrossViewNet n1(o1);
  torch::manual_seed(5);
  CrossViewNet n2(o2);
  n1->eval();
  n2->eval();
  torch::NoGradGuard ng;
  {
    auto p1 = n1->named_parameters(), p2 = n2->named_parameters();
    for (const auto& p : p1) p2[p.key()].narrow(0, 0, p.value().size(0)).copy_(p.value());
  }
  const torch::Tensor z1 = n1->forward(ground, sat).logits, z2 = n2->forward(ground, sat).logits;
  CHECK(torch::allclose(z2.slice(1, 0, 128, 2).slice(2, 0, 128, 2), z1, 1e-5, 1e-5));
  ModelOptions bad = o1;
  bad.output_subpixels = 3;
  CHECK_THROWS_WITH(CrossViewNet(bad), Catch::StartsWith("train: output_subpixels must be 1, 2 or 4"));
}

TEST_CASE("model: without the ground pool SAFA attends over every ground conv5_3 position") {
  torch::manual_seed(2);
  ModelOptions o = small(128, 4, Fusion::kSMG);
  CrossViewNet pooled(o);
  o.ground_pool = false;
  CrossViewNet unpooled(o);
  // A 64 x 128 ground image: conv5_3 is 4 x 8 = 32 positions (SAFA hidden 16), pooled 2 x 4 = 8 (4).
  CHECK(unpooled->safa_ground->w1.sizes().vec() == std::vector<std::int64_t>{8, 16, 32});
  CHECK(pooled->safa_ground->w1.sizes().vec() == std::vector<std::int64_t>{8, 4, 8});
  // Nothing else changes: the parameter counts differ by the ground SAFA's size alone.
  CHECK(parameterCount(*unpooled) - parameterCount(*pooled) == safaParameters(32) - safaParameters(8));
  unpooled->eval();
  torch::NoGradGuard ng;
  const auto out = unpooled->forward(torch::randn({2, 3, 64, 128}), torch::randn({2, 3, 128, 128}));
  CHECK(out.logits.sizes().vec() == std::vector<std::int64_t>{2, 128, 128});
  CHECK(out.matching.sizes().vec() == std::vector<std::int64_t>{2, 4, 4});
}

namespace {
// The networks' initialisation (He, zero biases) for a bare VGG16: the default's shrinking
// activations would leave conv5_3 mostly its biases.
void heInit(Vgg16& v) {
  torch::NoGradGuard ng;
  for (auto& conv : v->convs) {
    torch::nn::init::kaiming_normal_(conv->weight, 0, torch::kFanIn, torch::kReLU);
    conv->bias.zero_();
  }
}
// conv5_3's geometry for an eval-mode VGG16 of output stride s on x [1, 3, 32, 512]:
// - the input moved right by s px moves conv5_3 by one position, exactly, wherever the receptive
//   field stays inside the image (positions first .. first + count - 1 against one further right);
// - position p's receptive field is columns s p - left .. s p + right: a change outside it leaves
//   the features bit for bit the same, one at columns edge .. edge + 23 (inside it, but outside
//   the field the network would have undilated) reaches them (near a field's edge the influence is
//   small, the field's weight falling off towards it, hence the 1e-3).
void checkConv5Geometry(Vgg16& v, const torch::Tensor& x, std::int64_t s, std::int64_t first, std::int64_t count,
                        std::int64_t p, std::int64_t left, std::int64_t right, std::int64_t edge) {
  torch::NoGradGuard ng;
  const std::int64_t W = x.size(3);
  const torch::Tensor moved = torch::zeros_like(x);
  moved.narrow(3, s, W - s).copy_(x.narrow(3, 0, W - s));
  const torch::Tensor a = v->forward(x).conv5_3.narrow(3, first, count);
  const torch::Tensor b = v->forward(moved).conv5_3.narrow(3, first + 1, count);
  CHECK((a - b).abs().max().item<double>() <= 1e-4 * a.abs().max().item<double>());
  const auto at = [&](const torch::Tensor& in) { return v->forward(in).conv5_3.select(3, p); };
  const torch::Tensor base = at(x);
  torch::Tensor outside = x.clone();
  outside.narrow(3, s * p + right + 1, W - (s * p + right + 1)).normal_();
  outside.narrow(3, 0, s * p - left).normal_();
  CHECK((at(outside) - base).abs().max().item<double>() == 0);
  torch::Tensor near_edge = x.clone();
  near_edge.narrow(3, edge, 24).normal_();
  CHECK((at(near_edge) - base).abs().max().item<double>() > 1e-3 * base.abs().max().item<double>());
}
}  // namespace

TEST_CASE("model: the atrous VGG16 has conv5_3 at stride 8 with a receptive field of 188 px") {
  torch::manual_seed(5);
  Vgg16 plain(1.0 / 16, 1.0), atrous(1.0 / 16, 1.0, Norm::kNone, 8);
  // The same parameters under the same names: weights load into either.
  const auto pn = plain->named_parameters(), an = atrous->named_parameters();
  REQUIRE(pn.size() == an.size());
  for (const auto& p : pn) {
    REQUIRE(an.contains(p.key()));
    CHECK(an[p.key()].sizes() == p.value().sizes());
  }
  for (std::size_t c = 0; c < atrous->convs.size(); ++c)
    CHECK(atrous->convs[c]->options.dilation()->at(0) == (c >= 10 ? 2 : 1));
  heInit(plain);
  heInit(atrous);
  atrous->eval();
  plain->eval();
  torch::NoGradGuard ng;
  const torch::Tensor x = torch::randn({1, 3, 32, 512});
  CHECK(plain->forward(x).conv5_3.sizes().vec() == std::vector<std::int64_t>{1, 32, 2, 32});
  REQUIRE(atrous->forward(x).conv5_3.sizes().vec() == std::vector<std::int64_t>{1, 32, 4, 64});
  // Stride 8 (pools 1-3 stay aligned to a shift of 8). The receptive field: 92 px at conv4_3
  // (stride 8), + 3 x 2 x 2 x 8 for the three dilated convs: 188 px, columns 8p - 90 .. 8p + 97 for
  // position p (centre 8p + 3.5). Undilated it would be 140 px (8p - 66 .. 8p + 73): a change at
  // 8p + 74 .. 8p + 97 must reach position p.
  const std::int64_t p = 30;
  checkConv5Geometry(atrous, x, 8, 13, 37, p, 90, 97, 8 * p + 74);
}

TEST_CASE("model: the VGG16 at output stride 4 has conv5_3 at stride 4 with a receptive field of 184 px") {
  torch::manual_seed(7);
  CHECK_THROWS_WITH(Vgg16(1.0 / 16, 1.0, Norm::kNone, 1),
                    Catch::StartsWith("train: the VGG16's output stride must be 4, 8 or 16 px, not 1"));
  Vgg16 v(1.0 / 16, 1.0, Norm::kNone, 4);
  // conv1_1 .. conv3_3 undilated, conv4_x dilated by 2, conv5_x by 4 (padding = dilation).
  for (std::size_t c = 0; c < v->convs.size(); ++c) {
    const std::int64_t d = c >= 10 ? 4 : c >= 7 ? 2 : 1;
    CHECK(v->convs[c]->options.dilation()->at(0) == d);
    CHECK(c10::get<torch::ExpandingArray<2>>(v->convs[c]->options.padding())->at(0) == d);
  }
  heInit(v);
  v->eval();
  torch::NoGradGuard ng;
  const torch::Tensor x = torch::randn({1, 3, 32, 512});
  const Vgg16Features out = v->forward(x);
  CHECK(out.conv3_3.sizes().vec() == std::vector<std::int64_t>{1, 16, 8, 128});
  CHECK(out.conv4_3.sizes().vec() == std::vector<std::int64_t>{1, 32, 8, 128});
  REQUIRE(out.conv5_3.sizes().vec() == std::vector<std::int64_t>{1, 32, 8, 128});
  // Stride 4 (pools 1 and 2 stay aligned to a shift of 4). The receptive field: 40 px at conv3_3
  // (stride 4, columns 4p - 18 .. 4p + 21), + 3 x 2 x 2 x 4 for conv4 and + 3 x 2 x 4 x 4 for conv5:
  // 184 px, columns 4p - 90 .. 4p + 93. Undilated blocks 4 and 5 would reach 4p - 42 .. 4p + 45
  // only: a change at 4p + 70 .. 4p + 93 must reach position p.
  const std::int64_t p = 60;
  checkConv5Geometry(v, x, 4, 25, 75, p, 90, 93, 4 * p + 70);
}

TEST_CASE("model: satellite_stride 8 and 4 give the paper's network L/8 and L/4 cells, CVR keeps VGG16") {
  torch::manual_seed(6);
  ModelOptions o = small(128, 16, Fusion::kSMG);
  CHECK_THROWS_WITH(CrossViewNet(o), Catch::StartsWith("train: cells (N) must divide satellite_size / "
                                                       "satellite_stride (128 / 16)"));
  o.satellite_stride = 12;
  CHECK_THROWS_WITH(CrossViewNet(o), Catch::StartsWith("train: satellite_stride must be 4, 8 or 16 px"));
  // One conv5_3 position per cell: at stride 8 N = 16 and log2(128 / 16) = 3 decoder stages to 32,
  // 64 and 128 px, their skips conv3_3, conv2_2, conv1_2; at stride 4 N = 32 and 2 stages to 64 and
  // 128 px, skips conv2_2 and conv1_2.
  struct Case {
    int stride, cells;
    std::vector<int> skips;
  };
  for (const Case& c : {Case{8, 16, {2, 1, 0}}, Case{4, 32, {1, 0}}}) {
    INFO("stride " << c.stride << ", N = " << c.cells);
    o.satellite_stride = c.stride;
    o.cells = c.cells;
    CrossViewNet fine(o);
    REQUIRE(fine->stages.size() == c.skips.size());
    for (std::size_t i = 0; i < c.skips.size(); ++i) CHECK(fine->stages[i].skip == c.skips[i]);
    CHECK(fine->safa_sat->w1.sizes().vec() == std::vector<std::int64_t>{8, 1, 1});
    fine->eval();
    torch::NoGradGuard ng;
    const auto out = fine->forward(torch::randn({2, 3, 64, 128}), torch::randn({2, 3, 128, 128}));
    CHECK(out.logits.sizes().vec() == std::vector<std::int64_t>{2, 128, 128});
    CHECK(out.matching.sizes().vec() == std::vector<std::int64_t>{2, c.cells, c.cells});
    CHECK(out.matching.abs().max().item<float>() <= 1.0f + 1e-5f);
  }
  // N = 8 at stride 4: 4 x 4 conv5_3 positions per cell, and the decoder's first stage (output
  // L/8) has no skip (nothing is at L/8 at stride 4), its next (L/4) conv3_3.
  ModelOptions n8 = small(128, 8, Fusion::kSM);
  n8.satellite_stride = 4;
  CrossViewNet coarse8(n8);
  CHECK(coarse8->safa_sat->w1.sizes().vec() == std::vector<std::int64_t>{8, 8, 16});
  CHECK(coarse8->stages[0].skip == -1);
  CHECK(coarse8->stages[1].skip == 2);
  coarse8->eval();
  {
    torch::NoGradGuard ng;
    CHECK(coarse8->forward(torch::randn({1, 3, 64, 128}), torch::randn({1, 3, 128, 128})).logits.size(1) == 128);
  }
  // At N = 8 the stride changes only the satellite SAFA's positions (2 x 2 per cell instead of 1)
  // and, with N = 4, drops the skip at L/16 (nothing is at that scale at stride 8).
  ModelOptions c8 = small(128, 8, Fusion::kSMG), c16 = c8;
  c8.satellite_stride = 8;
  CHECK(parameterCount(*CrossViewNet(c8)) - parameterCount(*CrossViewNet(c16)) ==
        safaParameters(4) - safaParameters(1));
  ModelOptions n4 = small(128, 4, Fusion::kSM);
  CHECK(CrossViewNet(n4)->stages[0].skip == 4);
  n4.satellite_stride = 8;
  CrossViewNet coarse(n4);
  CHECK(coarse->stages[0].skip == -1);
  CHECK(coarse->stages[1].skip == 3);
  coarse->eval();
  torch::NoGradGuard ng;
  CHECK(coarse->forward(torch::randn({1, 3, 64, 128}), torch::randn({1, 3, 128, 128})).logits.size(1) == 128);
  // CVR ignores the option: its encoders are VGG16's.
  for (const int stride : {8, 4}) {
    o.satellite_stride = stride;
    o.cells = 128 / stride;
    CvrNet cvr(o);
    for (const auto& conv : cvr->vgg_sat->convs) CHECK(conv->options.dilation()->at(0) == 1);
    CHECK(parameterCount(*cvr) == parameterCount(*CvrNet(small(128, 8, Fusion::kSMG))));
  }
}

TEST_CASE("model: decoder_norm = batch puts a BatchNorm between each decoder conv but the last and its ReLU") {
  ModelOptions o = small(128, 4, Fusion::kSMG);
  o.keep_prob = 1;  // no dropout: train-mode forwards below are deterministic
  torch::manual_seed(3);
  CrossViewNet plain(o);
  o.decoder_norm = Norm::kBatch;
  torch::manual_seed(3);
  CrossViewNet normed(o);
  CHECK(parseNorm(normName(Norm::kBatch)) == Norm::kBatch);
  CHECK_THROWS_WITH(parseNorm("group"), Catch::StartsWith("train: unknown normalisation 'group'"));
  // log2(128 / 4) = 5 stages: norm1 in each, norm2 in all but the last (whose conv2 gives the logits).
  const auto stages = normed->stages.size();
  REQUIRE(stages == 5);
  std::int64_t norm_params = 0;
  for (std::size_t i = 0; i < stages; ++i) {
    const auto& st = normed->stages[i];
    REQUIRE(st.norm1);
    CHECK(st.norm1->options.num_features() == st.conv1->options.out_channels());
    CHECK(static_cast<bool>(st.norm2) == (i + 1 < stages));
    norm_params += 2 * st.conv1->options.out_channels() + (st.norm2 ? 2 * st.conv2->options.out_channels() : 0);
    CHECK_FALSE(plain->stages[i].norm1);
  }
  CHECK(parameterCount(*normed) - parameterCount(*plain) == norm_params);
  const auto named = normed->named_buffers();
  CHECK(named.contains("stage0_norm1.running_mean"));
  CHECK(named.contains("stage3_norm2.running_var"));
  CHECK_FALSE(named.contains("stage4_norm2.running_var"));

  const torch::Tensor ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
  torch::NoGradGuard ng;
  // Eval mode: y = (x - running_mean) / sqrt(running_var + eps) * weight + bias. At initialisation
  // (mean 0, variance 1, weight 1, bias 0) each norm scales by 1 / sqrt(1 + eps); with the running
  // variance set to 1 - eps every norm is the identity and the logits are the plain network's
  // (same seed, same conv weights). (The reference-implementation test in test_trainer.cpp checks
  // non-trivial statistics.)
  plain->eval();
  normed->eval();
  const torch::Tensor a = plain->forward(ground, sat).logits, init = normed->forward(ground, sat).logits;
  CHECK((init - a).abs().max().item<double>() > 0);  // the norms ran
  for (auto& st : normed->stages)
    for (auto* n : {&st.norm1, &st.norm2})
      if (*n) (*n)->running_var.fill_(1 - 1e-5);
  const torch::Tensor b = normed->forward(ground, sat).logits;
  CHECK((b - a).abs().max().item<double>() <= 1e-5 * a.abs().max().item<double>());
  // Train mode normalises by the batch's statistics: scaling one decoder conv's weights and bias
  // by 7 leaves the logits unchanged (up to eps), where it would scale the plain network's.
  normed->train();
  plain->train();
  const torch::Tensor before = normed->forward(ground, sat).logits, plain_before = plain->forward(ground, sat).logits;
  CHECK(normed->stages[0].norm1->num_batches_tracked.item<std::int64_t>() == 1);
  for (CrossViewNet* net : {&normed, &plain}) {
    (*net)->stages[2].conv1->weight.mul_(7);
    (*net)->stages[2].conv1->bias.mul_(7);
  }
  const torch::Tensor after = normed->forward(ground, sat).logits, plain_after = plain->forward(ground, sat).logits;
  CHECK((after - before).abs().max().item<double>() <= 1e-3 * before.abs().max().item<double>());
  CHECK((plain_after - plain_before).abs().max().item<double>() > 0.5 * plain_before.abs().max().item<double>());
}

TEST_CASE("model: encoder_norm = batch is VGG16 with a BatchNorm between every conv and its ReLU, in both networks") {
  torch::manual_seed(6);
  Vgg16 plain(0.125, 1.0);
  torch::manual_seed(6);
  Vgg16 normed(0.125, 1.0, Norm::kBatch);
  REQUIRE(normed->norms.size() == 13);
  CHECK(plain->norms.empty());
  for (std::size_t i = 0; i < 13; ++i)
    CHECK(normed->norms[i]->options.num_features() == normed->convs[i]->options.out_channels());
  const auto buffers = normed->named_buffers();
  CHECK(buffers.contains("norm1_1.running_mean"));
  CHECK(buffers.contains("norm5_3.running_var"));
  const torch::Tensor x = torch::randn({3, 3, 64, 64});
  torch::NoGradGuard ng;
  // Eval mode with running variance 1 - eps (mean 0, weight 1, bias 0): each norm is the identity,
  // so the features are the plain VGG's (same seed, same conv weights).
  plain->eval();
  normed->eval();
  for (auto& n : normed->norms) n->running_var.fill_(1 - 1e-5);
  const Vgg16Features a = plain->forward(x), b = normed->forward(x);
  CHECK((b.conv5_3 - a.conv5_3).abs().max().item<double>() <= 1e-5 * a.conv5_3.abs().max().item<double>());
  CHECK((b.conv1_2 - a.conv1_2).abs().max().item<double>() <= 1e-5 * a.conv1_2.abs().max().item<double>());
  // Train mode normalises with the batch's statistics: every output of norm1_1 over the batch and
  // the pixels has mean 0 and variance 1 per channel, so scaling conv1_1 by 7 changes nothing.
  normed->train();
  const torch::Tensor before = normed->forward(x).conv5_3;
  normed->convs[0]->weight.mul_(7);
  normed->convs[0]->bias.mul_(7);
  const torch::Tensor after = normed->forward(x).conv5_3;
  CHECK((after - before).abs().max().item<double>() <= 1e-3 * before.abs().max().item<double>());
  CHECK(normed->norms[0]->num_batches_tracked.item<std::int64_t>() == 2);
  // Both networks get it: CVR's encoders are the same VGG16.
  ModelOptions o = small(128, 4, Fusion::kSM);
  o.encoder_norm = Norm::kBatch;
  CHECK(CrossViewNet(o)->vgg_ground->norms.size() == 13);
  CHECK(CvrNet(o)->vgg_sat->norms.size() == 13);
}

TEST_CASE("model: matching_gain g is the paper's network with the decoder's weights on M times g") {
  for (Fusion f : {Fusion::kSM, Fusion::kM, Fusion::kSMG}) {
    INFO("fusion " << fusionName(f));
    ModelOptions o = small(128, 4, f);
    torch::manual_seed(4);
    CrossViewNet paper(o);
    o.matching_gain = 7.5;
    torch::manual_seed(4);
    CrossViewNet gained(o);
    paper->eval();
    gained->eval();
    torch::NoGradGuard ng;
    // M's input channel of the first transposed conv: after the cell descriptors (none for "M").
    const std::int64_t m_channel = f == Fusion::kM ? 0 : o.heads * paper->vgg_sat->widths()[4];
    const torch::Tensor ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
    const NetOutput before = paper->forward(ground, sat), g = gained->forward(ground, sat);
    CHECK((g.matching - before.matching).abs().max().item<float>() == 0.0f);  // the loss's M is unscaled
    CHECK((g.logits - before.logits).abs().max().item<float>() > 1e-4f);      // the decoder's is not
    paper->stages[0].up->weight[m_channel].mul_(7.5);
    const torch::Tensor after = paper->forward(ground, sat).logits;
    CHECK((g.logits - after).abs().max().item<float>() <= 1e-5f * after.abs().max().item<float>());
  }
  ModelOptions bad = small(128, 4, Fusion::kSM);
  bad.matching_gain = 0;
  CHECK_THROWS_WITH(CrossViewNet(bad), Catch::StartsWith("train: matching_gain must be within (0, 1000]"));
}

namespace {
// An NCHW network in eval mode against itself channels-last (the same function to float rounding)
// and under bfloat16 autocast (float32 logits within a tenth of their spread); leaves it
// channels-last.
void checkChannelsLastAndAutocast(CrossViewNet& net, const torch::Tensor& ground, const torch::Tensor& sat) {
  const torch::Tensor ref = net->forward(ground, sat).logits;
  REQUIRE(ref.std().item<double>() > 0);
  net->setChannelsLast(true);
  CHECK(torch::allclose(net->forward(ground, sat).logits, ref, 1e-4, 1e-5));
  torch::Tensor mixed;
  {
    const Bf16Autocast guard(true, torch::kCPU);
    mixed = net->forward(ground, sat).logits;
  }
  CHECK(mixed.scalar_type() == torch::kFloat);
  CHECK((mixed - ref).abs().max().item<double>() < 0.1 * ref.std().item<double>());
}
}  // namespace

TEST_CASE("model: ground_every_stage adds W_s g to each later stage's first conv, zero at initialisation") {
  for (Fusion f : {Fusion::kSG, Fusion::kSMG}) {
    INFO("fusion " << fusionName(f));
    ModelOptions o = small(128, 4, f);
    o.keep_prob = 1;
    torch::manual_seed(8);
    CrossViewNet plain(o);
    o.ground_every_stage = true;
    torch::manual_seed(8);
    CrossViewNet staged(o);
    const std::int64_t D = o.heads * plain->vgg_sat->widths()[4];
    // log2(128 / 4) = 5 stages; W_s in stages 1 .. 4, [conv1's out channels, D].
    REQUIRE(staged->stages.size() == 5);
    CHECK_FALSE(staged->stages[0].ground.defined());
    CHECK_FALSE(plain->stages[1].ground.defined());
    std::int64_t extra = 0;
    for (std::size_t s = 1; s < 5; ++s) {
      const auto& st = staged->stages[s];
      REQUIRE(st.ground.defined());
      CHECK(st.ground.sizes().vec() == std::vector<std::int64_t>{st.conv1->options.out_channels(), D});
      CHECK(st.ground.abs().max().item<float>() == 0.0f);
      extra += st.ground.numel();
    }
    CHECK(parameterCount(*staged) - parameterCount(*plain) == extra);
    CHECK(staged->named_parameters().contains("stage3_ground"));
    const torch::Tensor ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
    // At zero W_s a gradient still reaches it (g times the gradient of conv1's output's sum over
    // positions), so it learns from the first step.
    staged->train();
    staged->forward(ground, sat).logits.pow(2).mean().backward();
    for (std::size_t s = 1; s < 5; ++s) CHECK(staged->stages[s].ground.grad().abs().max().item<float>() > 0);
    plain->eval();
    staged->eval();
    torch::NoGradGuard ng;
    // Zeros drawn from no generator: every other weight is the plain network's of the same seed,
    // so at initialisation the function is the plain network's, bit for bit.
    const NetOutput a = plain->forward(ground, sat), b = staged->forward(ground, sat);
    CHECK(torch::equal(a.logits, b.logits));
    REQUIRE(b.ground.sizes().vec() == std::vector<std::int64_t>{2, D});
    CHECK(torch::allclose(b.ground.norm(2, 1), torch::ones({2}), 1e-5, 1e-6));
    CHECK(torch::equal(a.ground, b.ground));
    // W_2 = delta e_c g_0^T: ground row 0 gets delta |g_0|^2 = delta on stage 2's conv1 channel c,
    // row 1 delta g_0 . g_1, which is what adding those to conv1's bias does to the plain network.
    const std::int64_t c = 1;
    const double delta = 0.7, cos01 = (b.ground[0] * b.ground[1]).sum().item<double>();
    staged->stages[2].ground[c].copy_(delta * b.ground[0]);
    const torch::Tensor shifted = staged->forward(ground, sat).logits;
    CHECK((shifted - b.logits).abs().max().item<double>() > 1e-4);
    for (int row : {0, 1}) {
      INFO("ground row " << row);
      const double shift = row == 0 ? delta : delta * cos01;
      plain->stages[2].conv1->bias[c].add_(shift);
      const torch::Tensor ref = plain->forward(ground, sat).logits[row];
      plain->stages[2].conv1->bias[c].sub_(shift);
      CHECK((shifted[row] - ref).abs().max().item<double>() <= 1e-5 * ref.abs().max().item<double>() + 1e-6);
    }
    // Channels-last and bfloat16 autocast, W_s of every stage non-zero: the same function.
    for (std::size_t s = 1; s < 5; ++s) staged->stages[s].ground.normal_(0, 0.5);
    checkChannelsLastAndAutocast(staged, ground, sat);
  }
  ModelOptions bad = small(128, 4, Fusion::kSM);
  bad.ground_every_stage = true;
  CHECK_THROWS_WITH(CrossViewNet(bad), Catch::StartsWith("train: ground_every_stage needs a fusion with the ground"));
}

TEST_CASE("model: matching_every_stage appends cos(x, P_s g) to each stage's second conv input") {
  ModelOptions o = small(128, 4, Fusion::kSM);
  o.keep_prob = 1;
  torch::manual_seed(9);
  CrossViewNet plain(o);
  o.matching_every_stage = true;
  torch::manual_seed(9);
  CrossViewNet matched(o);
  const std::int64_t D = o.heads * plain->vgg_sat->widths()[4];
  REQUIRE(matched->stages.size() == 5);
  CHECK_FALSE(plain->stages[0].match.defined());
  std::int64_t extra = 0;
  for (std::size_t s = 0; s < 5; ++s) {
    const auto& st = matched->stages[s];
    const std::int64_t b = st.conv1->options.out_channels();
    REQUIRE(st.match.defined());
    CHECK(st.match.sizes().vec() == std::vector<std::int64_t>{b, D});
    CHECK(st.conv2->options.in_channels() == b + 1);
    CHECK(st.match.std().item<double>() > 0.5);                        // N(0, 1), not left at zero
    extra += st.match.numel() + st.conv2->options.out_channels() * 9;  // P_s and conv2's taps on the score
  }
  CHECK(parameterCount(*matched) - parameterCount(*plain) == extra);
  CHECK(matched->named_parameters().contains("stage4_match"));
  const torch::Tensor ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
  matched->train();
  matched->forward(ground, sat).logits.pow(2).mean().backward();
  for (std::size_t s = 0; s < 5; ++s) CHECK(matched->stages[s].match.grad().abs().max().item<float>() > 0);
  matched->eval();
  torch::NoGradGuard ng;
  // The plain network's weights with zero taps on the score: the plain network's function.
  auto mp = matched->named_parameters();
  for (const auto& kv : plain->named_parameters()) {
    torch::Tensor dst = mp[kv.key()];
    if (dst.sizes() == kv.value().sizes()) {
      dst.copy_(kv.value());
    } else {  // conv2.weight [c, b + 1, 3, 3]: plain's on the first b channels, zero on the score
      dst.zero_();
      dst.narrow(1, 0, kv.value().size(1)).copy_(kv.value());
    }
  }
  const NetOutput a = plain->forward(ground, sat), m0 = matched->forward(ground, sat);
  CHECK(torch::allclose(m0.logits, a.logits, 1e-5, 1e-6));
  // Known answer: the last stage's conv1 weights zero, so its activations are relu(bias) at every
  // position, and its conv2 only the score's centre tap (1): every logit of row r is then
  // cos(relu(bias), P_4 g_r), g_r the ground descriptor.
  auto& last = matched->stages[4];
  last.conv1->weight.zero_();
  last.conv1->bias.copy_(torch::linspace(-0.5, 1.5, last.conv1->bias.size(0)));
  last.conv2->weight.zero_();
  last.conv2->bias.zero_();
  const std::int64_t b = last.conv1->options.out_channels();
  last.conv2->weight[0][b][1][1] = 1.0f;
  const torch::Tensor x = torch::relu(last.conv1->bias);
  const NetOutput k = matched->forward(ground, sat);
  for (int r : {0, 1}) {
    INFO("ground row " << r);
    const torch::Tensor q = torch::mv(last.match, k.ground[r]);
    const double want = (x * q).sum().item<double>() / (x.norm().item<double>() * q.norm().item<double>());
    CHECK(std::abs(want) > 0.05);
    CHECK(k.logits[r].min().item<double>() == Approx(want).margin(1e-5));
    CHECK(k.logits[r].max().item<double>() == Approx(want).margin(1e-5));
  }
  // The cosine ignores P_s's scale and flips with its sign.
  last.match.mul_(3);
  CHECK(torch::allclose(matched->forward(ground, sat).logits, k.logits, 1e-5, 1e-6));
  last.match.neg_();
  CHECK(torch::allclose(matched->forward(ground, sat).logits, -k.logits, 1e-5, 1e-6));
  last.match.neg_();
  // Channels-last and bfloat16 autocast: the same function (the score in float32).
  for (std::size_t s = 0; s < 5; ++s) matched->stages[s].conv2->weight.normal_(0, 0.2);
  checkChannelsLastAndAutocast(matched, ground, sat);
}

TEST_CASE("model: upsample2x is the stride-2 transposed conv exactly, forward and gradients, NCHW and NHWC") {
  torch::manual_seed(5);
  struct Shape {
    int ci, co, h, w;
  };
  for (const Shape sh : {Shape{5, 3, 4, 7}, Shape{16, 16, 8, 8}, Shape{33, 4, 1, 1}, Shape{3, 1, 6, 2}})
    for (bool nhwc : {false, true}) {
      INFO(sh.ci << " -> " << sh.co << " channels at " << sh.h << " x " << sh.w << (nhwc ? ", NHWC" : ", NCHW"));
      torch::nn::ConvTranspose2d up(
          torch::nn::ConvTranspose2dOptions(sh.ci, sh.co, 3).stride(2).padding(1).output_padding(1));
      {
        torch::NoGradGuard ng;
        up->bias.normal_();  // the default init's bias is tiny: make its contribution visible
      }
      const auto fmt = nhwc ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
      const torch::Tensor x0 = torch::randn({2, sh.ci, sh.h, sh.w}).contiguous(fmt);
      const torch::Tensor seed = torch::randn({2, sh.co, 2 * sh.h, 2 * sh.w});
      const auto run = [&](bool mine) {
        up->zero_grad();
        const torch::Tensor x = x0.clone().requires_grad_(true);
        const torch::Tensor y = mine ? upsample2x(up, x) : up->forward(x);
        (y * seed).sum().backward();
        return std::vector<torch::Tensor>{y.detach(), x.grad().clone(), up->weight.grad().clone(),
                                          up->bias.grad().clone()};
      };
      const auto want = run(false), got = run(true);
      REQUIRE(got[0].sizes() == want[0].sizes());
      for (std::size_t i = 0; i < want.size(); ++i) {
        INFO("output, d/dx, d/dweight, d/dbias: " << i);
        CHECK(torch::allclose(got[i], want[i], 1e-4, 1e-5));
      }
    }
}

TEST_CASE("model: upsample2x's constant channels give what concatenating them does, forward and gradients") {
  torch::manual_seed(9);
  struct Shape {
    int cx, cg, co, h, w;
  };
  for (const Shape sh : {Shape{5, 3, 4, 4, 7}, Shape{9, 16, 8, 16, 16}, Shape{2, 6, 3, 1, 1}, Shape{1, 4, 2, 3, 2}})
    for (bool nhwc : {false, true}) {
      INFO(sh.cx << " + " << sh.cg << " constant -> " << sh.co << " channels at " << sh.h << " x " << sh.w
                 << (nhwc ? ", NHWC" : ", NCHW"));
      torch::nn::ConvTranspose2d up(
          torch::nn::ConvTranspose2dOptions(sh.cx + sh.cg, sh.co, 3).stride(2).padding(1).output_padding(1));
      {
        torch::NoGradGuard ng;
        up->bias.normal_();
      }
      const auto fmt = nhwc ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
      const torch::Tensor x0 = torch::randn({3, sh.cx, sh.h, sh.w}).contiguous(fmt);
      const torch::Tensor g0 = torch::randn({3, sh.cg});
      const torch::Tensor seed = torch::randn({3, sh.co, 2 * sh.h, 2 * sh.w});
      const auto run = [&](bool split) {
        up->zero_grad();
        const torch::Tensor x = x0.clone().requires_grad_(true), g = g0.clone().requires_grad_(true);
        const torch::Tensor y =
            split
                ? upsample2x(up, x, g)
                : upsample2x(
                      up, torch::cat({x, g.view({3, sh.cg, 1, 1}).expand({3, sh.cg, sh.h, sh.w})}, 1).contiguous(fmt));
        (y * seed).sum().backward();
        return std::vector<torch::Tensor>{y.detach(), x.grad().clone(), g.grad().clone(), up->weight.grad().clone(),
                                          up->bias.grad().clone()};
      };
      const auto want = run(false), got = run(true);
      REQUIRE(got[0].sizes() == want[0].sizes());
      for (std::size_t i = 0; i < want.size(); ++i) {
        INFO("output, d/dx, d/dconstant, d/dweight, d/dbias: " << i);
        CHECK(torch::allclose(got[i], want[i], 1e-4, 1e-5));
      }
    }
  torch::nn::ConvTranspose2d up(torch::nn::ConvTranspose2dOptions(6, 2, 3).stride(2).padding(1).output_padding(1));
  CHECK_THROWS_WITH(upsample2x(up, torch::randn({1, 4, 3, 3}), torch::randn({1, 3})),
                    "train: upsample2x: 4 + 3 input channels for a transposed conv of 6");
}

TEST_CASE("model: channels-last networks compute what NCHW ones do, and save NCHW state dicts") {
  const auto ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
  torch::manual_seed(6);
  CrossViewNet a(small(128, 4, Fusion::kSM));
  torch::manual_seed(6);
  CrossViewNet b(small(128, 4, Fusion::kSM));
  b->setChannelsLast(true);
  CHECK(b->vgg_sat->convs[0]->weight.is_contiguous(torch::MemoryFormat::ChannelsLast));
  CHECK(b->stages[0].up->weight.is_contiguous(torch::MemoryFormat::ChannelsLast));
  a->eval();
  b->eval();
  torch::NoGradGuard ng;
  const NetOutput oa = a->forward(ground, sat), ob = b->forward(ground, sat);
  CHECK(torch::allclose(oa.logits, ob.logits, 1e-4, 1e-5));
  CHECK(torch::allclose(oa.matching, ob.matching, 1e-4, 1e-6));
  CHECK(oa.logits.std().item<float>() > 0);
  torch::manual_seed(7);
  CvrNet c(small(128, 4, Fusion::kSM));
  torch::manual_seed(7);
  CvrNet d(small(128, 4, Fusion::kSM));
  d->setChannelsLast(true);
  c->eval();
  d->eval();
  CHECK(torch::allclose(c->forward(ground, sat), d->forward(ground, sat), 1e-4, 1e-6));
  // Back to NCHW, and the state dict on disk is NCHW-contiguous whatever the model's format.
  saveStateDict(*b, "cl.pt");
  b->setChannelsLast(false);
  CHECK(b->vgg_sat->convs[0]->weight.is_contiguous());
  for (const auto& kv : readStateDict("cl.pt")) {
    INFO(kv.key());
    CHECK(kv.value().is_contiguous());
  }
  std::remove("cl.pt");
}

TEST_CASE("model: BatchNorm VGG16s train alike channels-last and NCHW, narrow blocks' norms included") {
  // Width 1/16: the blocks have 4, 8, 16, 32 and 32 channels, so a channels-last VGG16 runs the
  // norms of blocks 1 and 2 in NCHW (LibTorch's channels-last BatchNorm is slow below 16 channels)
  // and those of blocks 3 to 5 channels-last. Training mode: batch statistics, running statistics
  // updated, gradients through both. (The whole network is not compared in training mode: there a
  // relative change of 1e-5 in its input moves some weights' gradients by ~2 %, so two layouts'
  // different rounding cannot be told from a wrong gradient.)
  torch::manual_seed(8);
  Vgg16 a(1.0 / 16, 1, Norm::kBatch), b(1.0 / 16, 1, Norm::kBatch);
  REQUIRE(a->widths()[1] < 16);
  REQUIRE(a->widths()[2] >= 16);
  {
    torch::NoGradGuard ng;
    for (std::size_t i = 0; i < a->parameters().size(); ++i) b->parameters()[i].copy_(a->parameters()[i]);
    for (auto& p : b->parameters())
      if (p.dim() == 4) p.set_data(p.data().contiguous(torch::MemoryFormat::ChannelsLast));
  }
  const torch::Tensor x = torch::randn({3, 3, 64, 64});
  const torch::Tensor g1 = torch::randn({3, 4, 64, 64}), g2 = torch::randn({3, 8, 32, 32}),
                      g3 = torch::randn({3, 16, 16, 16}), g5 = torch::randn({3, 32, 4, 4});
  const auto loss = [&](const Vgg16Features& f) {
    return (f.conv1_2 * g1).sum() + (f.conv2_2 * g2).sum() + (f.conv3_3 * g3).sum() + (f.conv5_3 * g5).sum();
  };
  const Vgg16Features fa = a->forward(x), fb = b->forward(x.contiguous(torch::MemoryFormat::ChannelsLast));
  loss(fa).backward();
  loss(fb).backward();
  for (const torch::Tensor* f : {&fb.conv1_2, &fb.conv2_2, &fb.conv3_3, &fb.conv5_3})
    CHECK(f->is_contiguous(torch::MemoryFormat::ChannelsLast));  // what the next conv and the decoder's skips get
  CHECK(torch::allclose(fa.conv2_2, fb.conv2_2, 1e-4, 1e-5));
  CHECK(torch::allclose(fa.conv5_3, fb.conv5_3, 1e-4, 1e-5));
  const auto pa = a->named_parameters(), pb = b->named_parameters();
  for (const auto& kv : pa) {
    INFO(kv.key());
    const torch::Tensor ga = kv.value().grad(), gb = pb[kv.key()].grad();
    const bool conv_bias = kv.key().rfind("conv", 0) == 0 && kv.key().find(".bias") != std::string::npos;
    if (conv_bias) {
      // A conv's bias before a BatchNorm has a gradient of exactly 0 (the norm subtracts the batch
      // mean): both only rounding, small against the same conv's weight gradient.
      const std::string weight = kv.key().substr(0, kv.key().find(".bias")) + ".weight";
      const double wscale = pa[weight].grad().abs().max().item<double>();
      CHECK(ga.abs().max().item<double>() <= 1e-4 * wscale);
      CHECK(gb.abs().max().item<double>() <= 1e-4 * wscale);
      continue;
    }
    const double scale = ga.abs().max().item<double>();
    CHECK(scale > 1e-3);
    CHECK((ga - gb).abs().max().item<double>() <= 1e-4 * scale);
  }
  const auto ba = a->named_buffers(), bb = b->named_buffers();
  for (const auto& kv : ba) {
    INFO(kv.key());
    CHECK(torch::allclose(kv.value().to(torch::kDouble), bb[kv.key()].to(torch::kDouble), 1e-5, 1e-6));
  }
}

TEST_CASE("model: decoder_norm networks compute alike channels-last and NCHW, narrow stages' norms included") {
  // small(): decoder_floor 4 at width 1/16, so the first stage's norms have 16 channels (run
  // channels-last) and the later stages' fewer (the NCHW detour of normRelu in model.cpp). Eval mode with
  // non-trivial statistics and affine weights (the norms do something): logits and every
  // parameter's gradient alike. Train mode, forward only: the batch statistics the decoder's norms
  // record alike. (Whole-network gradients in train mode are too sensitive to compare layouts: see
  // the VGG16 test above.)
  ModelOptions o = small(128, 4, Fusion::kSMG);
  o.keep_prob = 1;
  o.decoder_norm = Norm::kBatch;
  torch::manual_seed(21);
  CrossViewNet a(o);
  torch::manual_seed(21);
  CrossViewNet b(o);
  REQUIRE(a->stages.size() == 5);
  REQUIRE(a->stages[0].conv1->options.out_channels() >= 16);
  {
    torch::NoGradGuard ng;
    torch::manual_seed(22);
    for (auto& st : a->stages) {
      if (&st != &a->stages[0]) REQUIRE(st.conv1->options.out_channels() < 16);
      for (auto* n : {&st.norm1, &st.norm2})
        if (*n) {
          (*n)->running_mean.normal_(0, 0.3);
          (*n)->running_var.uniform_(0.5, 2);
          (*n)->weight.uniform_(0.5, 1.5);
          (*n)->bias.normal_(0, 0.2);
        }
    }
    const auto pa = a->named_parameters(), ba = a->named_buffers();
    for (auto& kv : b->named_parameters()) kv.value().copy_(pa[kv.key()]);
    for (auto& kv : b->named_buffers()) kv.value().copy_(ba[kv.key()]);
  }
  b->setChannelsLast(true);
  torch::manual_seed(23);
  const torch::Tensor ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
  const torch::Tensor w = torch::randn({2, 128, 128});
  a->eval();
  b->eval();
  const torch::Tensor la = a->forward(ground, sat).logits, lb = b->forward(ground, sat).logits;
  CHECK(la.std().item<double>() > 0);
  CHECK(torch::allclose(la, lb, 1e-4, 1e-5 * la.abs().max().item<double>()));
  (la * w).sum().backward();
  (lb * w).sum().backward();
  const auto pa = a->named_parameters(), pb = b->named_parameters();
  for (const auto& kv : pa) {
    INFO(kv.key());
    const torch::Tensor ga = kv.value().grad(), gb = pb[kv.key()].grad();
    const double scale = ga.abs().max().item<double>();
    CHECK(scale > 0);
    CHECK((ga - gb).abs().max().item<double>() <= 1e-4 * scale);
  }
  a->train();
  b->train();
  torch::NoGradGuard ng;
  a->forward(ground, sat);
  b->forward(ground, sat);
  const auto ba = a->named_buffers(), bb = b->named_buffers();
  int decoder_norms = 0;
  for (const auto& kv : ba) {
    if (kv.key().rfind("stage", 0) != 0 || kv.key().find("num_batches") != std::string::npos) continue;
    INFO(kv.key());
    ++decoder_norms;
    CHECK(torch::allclose(kv.value().to(torch::kDouble), bb[kv.key()].to(torch::kDouble), 1e-4, 1e-5));
  }
  CHECK(decoder_norms == 2 * 9);  // running_mean and running_var of 5 norm1 and 4 norm2
}

TEST_CASE("model: under Bf16Autocast the convolutions run in bfloat16, descriptors, matching and logits in float32") {
  // The benchmark's layout (atrous satellite encoder, N = L / 8, S+M+G, BatchNorm encoders, NHWC).
  ModelOptions o = small(128, 16, Fusion::kSMG);
  o.satellite_stride = 8;
  o.encoder_norm = Norm::kBatch;
  torch::manual_seed(11);
  CrossViewNet net(o);
  net->setChannelsLast(true);
  net->eval();
  torch::manual_seed(12);
  const auto ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
  torch::NoGradGuard ng;
  const NetOutput ref = net->forward(ground, sat);
  NetOutput off, mixed;
  {
    const Bf16Autocast guard(false, torch::kCPU);
    off = net->forward(ground, sat);
  }
  CHECK(torch::equal(off.logits, ref.logits));  // on = false changes nothing
  {
    const Bf16Autocast guard(true, torch::kCPU);
    CHECK(at::autocast::is_cpu_enabled());
    // What the guard makes of a convolution: bfloat16.
    CHECK(net->vgg_sat->convs[0]->forward(sat).scalar_type() == torch::kBFloat16);
    mixed = net->forward(ground, sat);
  }
  CHECK_FALSE(at::autocast::is_cpu_enabled());  // restored
  CHECK(mixed.logits.scalar_type() == torch::kFloat);
  CHECK(mixed.matching.scalar_type() == torch::kFloat);
  // The same function up to bfloat16's rounding (8 significant bits, ~0.4 %): not equal, but close
  // relative to the logits' spread, and the cosines within a few hundredths.
  const double spread = ref.logits.std().item<double>();
  const double d_logits = (mixed.logits - ref.logits).abs().max().item<double>();
  const double d_match = (mixed.matching - ref.matching).abs().max().item<double>();
  INFO("logit spread " << spread << ", max logit difference " << d_logits << ", max cosine difference " << d_match);
  CHECK(d_logits > 0);
  CHECK(d_logits < 0.1 * spread);
  CHECK(d_match < 0.03);
  // The matching is float32 arithmetic on the (rounded) features: its cosines are cosines.
  CHECK(mixed.matching.abs().max().item<double>() <= 1 + 1e-6);
  // A plain pass after the guard is float32 again, bit for bit.
  CHECK(torch::equal(net->forward(ground, sat).logits, ref.logits));
  // The guard drops autocast's cast weights when it ends: a pass under a new guard after the
  // weights change sees the new weights (a stale cache would repeat `mixed`).
  net->vgg_sat->convs[0]->weight.mul_(0.5);
  NetOutput changed;
  {
    const Bf16Autocast guard(true, torch::kCPU);
    changed = net->forward(ground, sat);
  }
  CHECK_FALSE(torch::allclose(changed.logits, mixed.logits, 1e-3, 1e-3));
  // CVR: float32 regression output, close to the float32 pass.
  torch::manual_seed(13);
  CvrNet cvr(small(128, 4, Fusion::kSM));
  cvr->setChannelsLast(true);
  cvr->eval();
  const torch::Tensor cref = cvr->forward(ground, sat);
  torch::Tensor cmix;
  {
    const Bf16Autocast guard(true, torch::kCPU);
    cmix = cvr->forward(ground, sat);
  }
  CHECK(cmix.scalar_type() == torch::kFloat);
  CHECK((cmix - cref).abs().max().item<double>() < 0.05 * cref.abs().max().item<double>() + 1e-3);
}

TEST_CASE("model: a training step under Bf16Autocast gives float32 gradients close to float32's") {
  torch::manual_seed(21);
  CrossViewNet net(small(128, 4, Fusion::kSM));
  net->setChannelsLast(true);
  net->train();
  torch::manual_seed(22);
  const auto ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
  const torch::Tensor target = torch::softmax(torch::randn({2, 128 * 128}), 1).view({2, 128, 128});
  const auto gradients = [&](bool bf16, std::uint64_t dropout_seed) {
    net->zero_grad();
    torch::manual_seed(dropout_seed);
    NetOutput o;
    {
      const Bf16Autocast guard(bf16, torch::kCPU);
      o = net->forward(ground, sat);
    }
    (heatmapLoss(o.logits, target) + 10 * infoNceLoss(o.matching, target)).backward();
    std::vector<torch::Tensor> g;
    for (const auto& p : net->parameters()) {
      REQUIRE(p.scalar_type() == torch::kFloat);
      REQUIRE(p.grad().defined());
      CHECK(p.grad().scalar_type() == torch::kFloat);
      g.push_back(p.grad().flatten().clone());
    }
    return torch::cat(g);
  };
  const torch::Tensor g32 = gradients(false, 23), g16 = gradients(true, 23), other = gradients(false, 24);
  const auto cosine = [](const torch::Tensor& a, const torch::Tensor& b) {
    return (a * b).sum().item<double>() / (a.norm() * b.norm()).item<double>();
  };
  // bfloat16's rounding of the activations moves the gradient less than training's own noise
  // does: other dropout masks on the same batch (in float32) turn it further than autocast does
  // with the same masks; and its length stays within a few per cent (measured: cosine 0.978
  // against 0.654 for the other masks, lengths within 1.3 %).
  const double c16 = cosine(g32, g16), c_other = cosine(g32, other);
  INFO("cosine to bf16 " << c16 << ", to other dropout masks " << c_other << ", norms " << g32.norm().item<double>()
                         << " / " << g16.norm().item<double>());
  CHECK(c16 > 0.95);
  CHECK(c16 > c_other);
  CHECK(g16.norm().item<double>() == Approx(g32.norm().item<double>()).epsilon(0.05));
}

namespace {
// Central finite differences of a scalar function against autograd, at a few coordinates.
void checkGradient(const std::function<torch::Tensor(const torch::Tensor&)>& f, torch::Tensor x) {
  x = x.to(torch::kDouble).detach().requires_grad_(true);
  const torch::Tensor g = torch::autograd::grad({f(x)}, {x})[0];
  const double h = 1e-6;
  const auto flat = x.detach().flatten();
  for (std::int64_t i = 0; i < flat.numel(); i += std::max<std::int64_t>(1, flat.numel() / 23)) {
    torch::Tensor xp = flat.clone(), xm = flat.clone();
    xp[i] += h;
    xm[i] -= h;
    const double fd = (f(xp.view(x.sizes())).item<double>() - f(xm.view(x.sizes())).item<double>()) / (2 * h);
    INFO("element " << i);
    CHECK(g.flatten()[i].item<double>() == Approx(fd).margin(1e-7).epsilon(1e-5));
  }
}

torch::Tensor gaussianTargets(int B, int L, double sigma) {
  torch::Tensor t = torch::empty({B, L, L}, torch::kFloat);
  for (int b = 0; b < B; ++b) cvml::loader::gaussianTarget(t[b].data_ptr<float>(), L, 3.3 + 5 * b, 9.7 - 2 * b, sigma);
  return t.to(torch::kDouble);
}
}  // namespace

TEST_CASE("losses: the infoNCE positives at the paper's resolution are the seed's, within 3.03 sigma") {
  // L = 512, N = 8 (64-px cells), sigma = 4 px: the seed keeps the cells where its peak-1 Gaussian
  // exp(-d^2 / 2 sigma^2) reaches 1e-2 at some pixel centre, i.e. d <= 12.1 px. The normalised target
  // peaks under 1e-2 itself, so an absolute floor would keep nothing.
  const int L = 512;
  const double sigma = cvml::loader::defaultTargetSigma(L);
  REQUIRE(sigma == 4.0);
  const auto weights = [&](double x, double y) {
    torch::Tensor t = torch::empty({1, L, L}, torch::kFloat);
    cvml::loader::gaussianTarget(t[0].data_ptr<float>(), L, x, y, sigma);
    CHECK(t.max().item<double>() < 1e-2);
    return infoNceWeights(t.to(torch::kDouble), 8);
  };
  const auto g = [&](double d) { return std::exp(-d * d / (2 * sigma * sigma)); };
  // (100.5, 300.5): 27.5 px or more from every cell border, one positive cell (row 4, column 1).
  torch::Tensor w = weights(100.5, 300.5);
  CHECK(w[0][4][1].item<double>() == Approx(1.0));
  CHECK(w.sum().item<double>() == Approx(1.0));
  // (74.5, 300.5): column 0's nearest pixel centre (63.5) is 11 px away, g = 0.023: kept, weighted
  // by g against column 1's peak g(0) = 1.
  w = weights(74.5, 300.5);
  CHECK(w[0][4][0].item<double>() == Approx(g(11) / (1 + g(11))).epsilon(1e-4));
  CHECK(w[0][4][1].item<double>() == Approx(1 / (1 + g(11))).epsilon(1e-4));
  CHECK(w.sum().item<double>() == Approx(1.0));
  // (76.5, 300.5): 13 px away, g = 0.0051 < 1e-2: dropped.
  w = weights(76.5, 300.5);
  CHECK(w[0][4][0].item<double>() == 0.0);
  CHECK(w[0][4][1].item<double>() == Approx(1.0));
  // And L_sim is not 0: equal scores cost log(64).
  torch::Tensor t = torch::empty({1, L, L}, torch::kFloat);
  cvml::loader::gaussianTarget(t[0].data_ptr<float>(), L, 74.5, 300.5, sigma);
  CHECK(infoNceLoss(torch::zeros({1, 8, 8}), t).item<double>() == Approx(std::log(64.0)));
}

TEST_CASE("losses: gradients of L_out and L_sim match finite differences") {
  torch::manual_seed(3);
  const torch::Tensor target = gaussianTargets(2, 16, 1.5);
  checkGradient([&](const torch::Tensor& x) { return heatmapLoss(x, target); }, torch::randn({2, 16, 16}));
  checkGradient([&](const torch::Tensor& x) { return infoNceLoss(x, target); }, torch::rand({2, 4, 4}) * 2 - 1);
  const torch::Tensor cam = torch::tensor({{3.0, 12.0}, {8.0, 8.0}}, torch::kDouble);
  checkGradient([&](const torch::Tensor& x) { return cvrLoss(x, cam, 16); }, torch::randn({2, 2}));
}

TEST_CASE("losses: closed-form values and the infoNCE weights of hand-made targets") {
  // A uniform prediction costs log(L^2) whatever the target; equal scores cost log(N^2).
  const torch::Tensor target = gaussianTargets(3, 16, 2.0);
  CHECK(heatmapLoss(torch::zeros({3, 16, 16}, torch::kDouble), target).item<double>() == Approx(std::log(256.0)));
  CHECK(infoNceLoss(torch::full({3, 4, 4}, 0.3, torch::kDouble), target).item<double>() == Approx(std::log(16.0)));
  // A perfect one-hot prediction of a one-hot target costs 0.
  torch::Tensor onehot = torch::zeros({1, 8, 8}, torch::kDouble);
  onehot[0][2][5] = 1;
  CHECK(heatmapLoss(onehot * 1000, onehot).item<double>() == Approx(0).margin(1e-9));

  // Weights: the target max-pooled to N x N, cells under 1e-2 of the sample's peak dropped,
  // renormalised.
  torch::Tensor t = torch::zeros({2, 8, 8}, torch::kDouble);
  t[0][1][1] = 0.5;    // cell (0, 0), the peak: the floor is 0.005
  t[0][0][1] = 0.3;    // same cell: the max (0.5) counts
  t[0][6][7] = 0.195;  // cell (1, 1)
  t[0][5][2] = 0.004;  // cell (1, 0): under the floor, dropped
  t[1][4][4] = 1.0;    // a delta in cell (1, 1)
  const torch::Tensor w = infoNceWeights(t, 2);
  CHECK(w[0][0][0].item<double>() == Approx(0.5 / 0.695));
  CHECK(w[0][1][1].item<double>() == Approx(0.195 / 0.695));
  CHECK(w[0][1][0].item<double>() == 0.0);
  CHECK(w[0][0][1].item<double>() == 0.0);
  CHECK(w[1][1][1].item<double>() == 1.0);
  CHECK(w[1].sum().item<double>() == Approx(1.0));
  // With the weights one-hot on cell c, L_sim = -log softmax(M / tau)_c.
  torch::Tensor m = torch::zeros({1, 2, 2}, torch::kDouble);
  m[0][1][1] = 0.5;
  const double expect = -std::log(std::exp(5.0) / (3 + std::exp(5.0)));
  CHECK(infoNceLoss(m, t.slice(0, 1, 2)).item<double>() == Approx(expect));
  // CVR's target: the offset from the centre over half the patch.
  CHECK(torch::allclose(cvrTarget(torch::tensor({{256.0, 0.0}}), 512), torch::tensor({{0.0, -1.0}})));
}

TEST_CASE("losses: with orientation negatives one softmax runs over every map, the target on map 0") {
  // (The targets come from float: their sums miss 1 by ~1e-9, hence the relative 1e-8.)
  const torch::Tensor target = gaussianTargets(3, 16, 2.0);
  torch::manual_seed(4);
  const torch::Tensor logits = torch::randn({3, 16, 16}, torch::kDouble);
  const torch::Tensor matching = torch::rand({3, 4, 4}, torch::kDouble) * 2 - 1;
  const double l_out = heatmapLoss(logits, target).item<double>();
  const double l_sim = infoNceLoss(matching, target).item<double>();
  // One map ([B, 1, ...]) is the paper's loss.
  CHECK(heatmapLoss(logits.unsqueeze(1), target).item<double>() == Approx(l_out).epsilon(1e-8));
  CHECK(infoNceLoss(matching.unsqueeze(1), target).item<double>() == Approx(l_sim).epsilon(1e-8));
  // K turned copies that score exactly as the aligned map: the shared softmax spreads each cell's
  // mass over 1 + K maps, log(1 + K) more.
  CHECK(heatmapLoss(logits.unsqueeze(1).expand({3, 3, 16, 16}), target).item<double>() ==
        Approx(l_out + std::log(3.0)).epsilon(1e-8));
  CHECK(infoNceLoss(matching.unsqueeze(1).expand({3, 4, 4, 4}), target).item<double>() ==
        Approx(l_sim + std::log(4.0)).epsilon(1e-8));
  // Copies far below the aligned map cost nothing; a copy far above costs its margin.
  CHECK(heatmapLoss(torch::stack({logits, logits - 100}, 1), target).item<double>() == Approx(l_out).epsilon(1e-8));
  const double above = heatmapLoss(torch::stack({logits, logits + 30}, 1), target).item<double>();
  CHECK(above == Approx(l_out + std::log1p(std::exp(30.0))).epsilon(1e-8));
  // A copy that wins only where the target is 0 still costs: the aligned cells lose that mass.
  torch::Tensor onehot = torch::zeros({1, 8, 8}, torch::kDouble);
  onehot[0][2][5] = 1;
  torch::Tensor copy = torch::zeros({1, 8, 8}, torch::kDouble);
  copy[0][6][1] = std::log(64.0);  // softmax masses: aligned map 64 x e^0, copy 63 x e^0 + 64
  CHECK(heatmapLoss(torch::stack({torch::zeros({1, 8, 8}, torch::kDouble), copy}, 1), onehot).item<double>() ==
        Approx(std::log(64.0 + 63.0 + 64.0)));
  const torch::Tensor x = torch::randn({2, 2, 16, 16}, torch::kDouble);
  checkGradient([&](const torch::Tensor& v) { return heatmapLoss(v, target.slice(0, 0, 2)); }, x);
  checkGradient([&](const torch::Tensor& v) { return infoNceLoss(v, target.slice(0, 0, 2)); },
                torch::rand({2, 3, 4, 4}, torch::kDouble) * 2 - 1);
  CHECK_THROWS_WITH(heatmapLoss(torch::zeros({3, 2, 8, 8}), target), Catch::StartsWith("train: heatmapLoss"));
}

TEST_CASE("losses: with negatives for part of the batch each sample's softmax runs over its own maps") {
  // Closed form: zero logits and a one-hot target. A sample with R maps of L x L cells costs
  // log(R L^2), one with a single map log(L^2); the batch loss is the mean over the samples.
  const std::int64_t L = 8, N = 4;
  torch::Tensor onehot = torch::zeros({3, L, L}, torch::kDouble);
  for (int b = 0; b < 3; ++b) onehot[b][b + 1][2 * b] = 1;
  const torch::Tensor zeros = torch::zeros({2 * 3 + 1, L, L}, torch::kDouble);  // turned 2 of 3, 3 maps
  CHECK(heatmapLoss(zeros, onehot, TurnedRows{2, 3}).item<double>() ==
        Approx((2 * std::log(3.0 * L * L) + std::log(1.0 * L * L)) / 3).epsilon(1e-12));
  // infoNCE: one positive cell each (the one-hot max-pooled), all scores 0 -> log(R N^2) likewise.
  CHECK(infoNceLoss(torch::zeros({2 * 3 + 1, N, N}, torch::kDouble), onehot, TurnedRows{2, 3}).item<double>() ==
        Approx((2 * std::log(3.0 * N * N) + std::log(1.0 * N * N)) / 3).epsilon(1e-12));
  // Random scores: each sample's loss on its own rows, averaged; turned = B and turned = 0 are the
  // [B, R, ...] and plain forms.
  const torch::Tensor target = gaussianTargets(4, 16, 2.0);
  torch::manual_seed(9);
  const std::int64_t turned = 1, maps = 3, rows = turned * maps + (4 - turned);
  const torch::Tensor logits = torch::randn({rows, 16, 16}, torch::kDouble);
  const torch::Tensor matching = torch::rand({rows, 4, 4}, torch::kDouble) * 2 - 1;
  double per_out = 0, per_sim = 0;
  for (std::int64_t b = 0; b < 4; ++b) {
    const std::int64_t first = b < turned ? b * maps : turned * maps + (b - turned), n = b < turned ? maps : 1;
    per_out += heatmapLoss(logits.narrow(0, first, n).unsqueeze(0), target.narrow(0, b, 1)).item<double>() / 4;
    per_sim += infoNceLoss(matching.narrow(0, first, n).unsqueeze(0), target.narrow(0, b, 1)).item<double>() / 4;
  }
  CHECK(heatmapLoss(logits, target, TurnedRows{turned, maps}).item<double>() == Approx(per_out).epsilon(1e-12));
  CHECK(infoNceLoss(matching, target, TurnedRows{turned, maps}, 0.1).item<double>() == Approx(per_sim).epsilon(1e-12));
  const torch::Tensor all = torch::randn({4 * 2, 16, 16}, torch::kDouble);
  // (Bit for bit: a run at fraction 1 trains exactly as before the partly turned form existed.)
  CHECK(torch::equal(heatmapLoss(all, target, TurnedRows{4, 2}), heatmapLoss(all.view({4, 2, 16, 16}), target)));
  CHECK(torch::equal(heatmapLoss(all.narrow(0, 0, 4), target, TurnedRows{0, 2}),
                     heatmapLoss(all.narrow(0, 0, 4), target)));
  checkGradient([&](const torch::Tensor& v) { return heatmapLoss(v, target, TurnedRows{turned, maps}); }, logits);
  CHECK_THROWS_WITH(heatmapLoss(logits.narrow(0, 0, rows - 1), target, TurnedRows{turned, maps}),
                    Catch::Contains("turned * maps + (B - turned)"));
  CHECK_THROWS_WITH(infoNceLoss(matching, target, TurnedRows{5, 1}), Catch::Contains("0 <= turned <= B"));
}

TEST_CASE("model: ground-image counts per patch give each patch's rows as its own forward does") {
  // Patches 0 .. 2 with 2, 1 and 3 ground images: the mixed batch's rows equal those of a forward
  // of each patch alone with its ground images (eval mode: no batch statistics, no dropout).
  torch::manual_seed(5);
  CrossViewNet net(small(64, 4, Fusion::kSMG));
  net->eval();
  torch::NoGradGuard ng;
  const torch::Tensor sat = torch::randn({3, 3, 64, 64}), ground = torch::randn({6, 3, 64, 128});
  const std::vector<std::int64_t> counts{2, 1, 3};
  const NetOutput mixed = net->forward(ground, sat, counts);
  REQUIRE(mixed.logits.sizes().vec() == std::vector<std::int64_t>{6, 64, 64});
  REQUIRE(mixed.matching.sizes().vec() == std::vector<std::int64_t>{6, 4, 4});
  std::int64_t row = 0;
  for (std::int64_t b = 0; b < 3; ++b) {
    INFO("patch " << b);
    const std::int64_t n = counts[static_cast<std::size_t>(b)];
    const NetOutput alone = net->forward(ground.narrow(0, row, n), sat.narrow(0, b, 1));
    CHECK(torch::allclose(mixed.logits.narrow(0, row, n), alone.logits, 1e-4, 1e-5));
    CHECK(torch::allclose(mixed.matching.narrow(0, row, n), alone.matching, 1e-4, 1e-5));
    row += n;
  }
  // Equal counts are the uniform form.
  const NetOutput two = net->forward(ground, sat, {2, 2, 2});
  CHECK(torch::equal(two.logits, net->forward(ground, sat).logits));
  CHECK_THROWS_WITH(net->forward(ground, sat, {2, 1, 2}), Catch::Contains("sum of the ground rows per patch"));
  CHECK_THROWS_WITH(net->forward(ground, sat, {6, 0, 0}), Catch::Contains("each >= 1"));
  CHECK_THROWS_WITH(net->forward(ground, sat, {3, 3}), Catch::Contains("each of the 3 satellite patches"));
}

TEST_CASE("model: repeatRows is repeat_interleave by counts, keeps channels-last, and sums the copies' gradients") {
  torch::manual_seed(3);
  const std::vector<std::int64_t> counts{2, 1, 1, 3, 3};
  const torch::Tensor idx = torch::tensor(counts, torch::kLong);
  for (bool nhwc : {false, true}) {
    INFO((nhwc ? "channels-last" : "contiguous") << " [5, 6, 4, 3]");
    const auto fmt = nhwc ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
    const torch::Tensor x0 = torch::randn({5, 6, 4, 3}).contiguous(fmt);
    const torch::Tensor seed = torch::randn({10, 6, 4, 3});
    const torch::Tensor x = x0.clone().requires_grad_(true);
    const torch::Tensor y = repeatRows(x, counts);
    CHECK(torch::equal(y, x0.repeat_interleave(idx, 0)));
    CHECK(y.is_contiguous(fmt));
    (y * seed).sum().backward();
    // Row b's gradient: the sum of its copies' seeds.
    std::int64_t row = 0;
    for (std::int64_t b = 0; b < 5; ++b) {
      const std::int64_t n = counts[static_cast<std::size_t>(b)];
      CHECK(torch::allclose(x.grad()[b], seed.narrow(0, row, n).sum(0), 1e-6, 1e-6));
      row += n;
    }
  }
  // Other ranks (the [B, N, N, D] cell descriptors, 2-D rows), a single run, counts of 1.
  const torch::Tensor d = torch::randn({3, 2, 2, 5});
  CHECK(torch::equal(repeatRows(d, {4, 4, 4}), d.repeat_interleave(4, 0)));
  CHECK(torch::equal(repeatRows(d, {1, 1, 1}), d));
  const torch::Tensor m = torch::randn({2, 7});
  CHECK(torch::equal(repeatRows(m, {1, 2}), torch::cat({m[0].unsqueeze(0), m[1].unsqueeze(0).expand({2, 7})})));
  CHECK_THROWS_WITH(repeatRows(m, {1}), "train: repeatRows: one count >= 1 for each of the 2 rows, not 1 counts");
  CHECK_THROWS_WITH(repeatRows(m, {1, 0}), "train: repeatRows: one count >= 1 for each of the 2 rows, not 2 counts");
}

TEST_CASE("model: mixed ground-image counts per patch train the weights as the patches repeated would") {
  // Eval mode (running BatchNorm statistics, no dropout): a forward with rows_per_patch {3, 1, 2}
  // is the same function of the weights as one with each patch repeated for its ground images, so
  // every parameter's gradient must agree; channels-last, as the CPU trains.
  torch::manual_seed(11);
  ModelOptions o = small(64, 4, Fusion::kSMG);
  o.encoder_norm = Norm::kBatch;
  CrossViewNet net(o);
  net->setChannelsLast(true);
  net->eval();
  const torch::Tensor sat = torch::randn({3, 3, 64, 64}), ground = torch::randn({6, 3, 64, 128});
  const std::vector<std::int64_t> counts{3, 1, 2};
  const torch::Tensor seed = torch::randn({6, 64, 64}), seed_m = torch::randn({6, 4, 4});
  const auto grads = [&](bool repeated) {
    net->zero_grad();
    const NetOutput out = repeated ? net->forward(ground, sat.repeat_interleave(torch::tensor(counts), 0))
                                   : net->forward(ground, sat, counts);
    ((out.logits * seed).sum() + (out.matching * seed_m).sum()).backward();
    std::vector<torch::Tensor> g;
    for (const auto& p : net->parameters()) g.push_back(p.grad().defined() ? p.grad().clone() : torch::zeros_like(p));
    return g;
  };
  const auto want = grads(true), got = grads(false);
  REQUIRE(want.size() == got.size());
  int nonzero = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    INFO("parameter " << i);
    CHECK(torch::allclose(got[i], want[i], 1e-3, 1e-5));
    nonzero += want[i].abs().max().item<double>() > 0;
  }
  CHECK(nonzero > static_cast<int>(want.size()) / 2);
}

TEST_CASE("losses: orientation negatives are the panorama turned by distinct multiples of 22.5 deg") {
  // Column c of panorama b holds 1000 b + c in every row and channel, so a copy's columns say
  // exactly which shift made them.
  const std::int64_t B = 2, W = 32;
  torch::Tensor ground = torch::arange(W, torch::kFloat).view({1, 1, 1, W}).expand({B, 3, 4, W}).clone();
  ground[1] += 1000;
  const int K = 3;
  Pcg32 rng(11, 5);
  const OrientationNegatives n = orientationNegatives(ground, K, rng);
  REQUIRE(n.ground.sizes().vec() == std::vector<std::int64_t>{B * (1 + K), 3, 4, W});
  REQUIRE(n.shifts.sizes().vec() == std::vector<std::int64_t>{B, K});
  for (std::int64_t b = 0; b < B; ++b) {
    CHECK(torch::equal(n.ground[b * (1 + K)], ground[b]));  // row b (1 + K): the aligned panorama
    std::set<std::int64_t> seen;
    for (int r = 1; r <= K; ++r) {
      const std::int64_t k = n.shifts[b][r - 1].item<std::int64_t>();
      INFO("sample " << b << ", copy " << r << ", k = " << k);
      CHECK(k >= 1);
      CHECK(k <= 15);
      seen.insert(k);
      // Content moves right by k W / 16 columns: out[c] = pano[(c - k W / 16) mod W].
      const torch::Tensor row = n.ground[b * (1 + K) + r];
      for (std::int64_t c = 0; c < W; ++c)
        CHECK(row[2][3][c].item<float>() == static_cast<float>(1000 * b + ((c - k * (W / 16)) % W + W) % W));
    }
    CHECK(seen.size() == static_cast<std::size_t>(K));  // distinct turns
  }
  // The same generator state draws the same turns; all 15 are used at K = 15.
  Pcg32 again(11, 5);
  CHECK(torch::equal(orientationNegatives(ground, K, again).shifts, n.shifts));
  Pcg32 all(3, 1);
  const torch::Tensor k15 = std::get<0>(orientationNegatives(ground, 15, all).shifts[0].sort());
  CHECK(torch::equal(k15, torch::arange(1, 16, torch::kLong)));
  CHECK(orientationNegatives(ground, 0, all).ground.size(0) == B);
  CHECK_THROWS_WITH(orientationNegatives(ground, 16, all), Catch::Contains("0 to 15"));
  CHECK_THROWS_WITH(orientationNegatives(ground.narrow(3, 0, 24), 1, all), Catch::Contains("multiple of 16"));
}

TEST_CASE("losses: the right-angle share weighs how often a negative is turned by 90, 180 or 270 deg") {
  // Column c of every panorama holds c, so the shifts are read back from the copies themselves
  // (the shift check above) and from `shifts`; here only the draws' frequencies matter.
  const std::int64_t B = 6000;
  const torch::Tensor ground = torch::arange(16, torch::kFloat).view({1, 1, 1, 16}).expand({B, 3, 1, 16}).clone();
  const auto isRight = [](std::int64_t k) { return k % 4 == 0; };
  const auto counts = [&](int K, double share, std::uint64_t seed) {
    Pcg32 rng(seed, 1);
    const OrientationNegatives n = orientationNegatives(ground, K, rng, share);
    for (std::int64_t b = 0; b < B; b += 997)  // the copies are the turns `shifts` says
      for (int r = 1; r <= K; ++r)
        CHECK(n.ground[b * (1 + K) + r][0][0][0].item<float>() ==
              static_cast<float>((16 - n.shifts[b][r - 1].item<std::int64_t>()) % 16));
    std::vector<std::int64_t> per_k(16, 0);
    const auto k = n.shifts.accessor<std::int64_t, 2>();
    for (std::int64_t b = 0; b < B; ++b)
      for (int r = 0; r < K; ++r) ++per_k[static_cast<std::size_t>(k[b][r])];
    return std::make_pair(per_k, n.shifts);
  };
  // The default (3 / 15): every turn alike, B / 15 = 400 each (binomial sd 19; 5 sd allowed).
  {
    const auto [per_k, shifts] = counts(1, kUniformRightAngleShare, 1);
    CHECK(per_k[0] == 0);
    for (int k = 1; k <= 15; ++k) {
      INFO("k = " << k << ": " << per_k[static_cast<std::size_t>(k)]);
      CHECK(std::abs(per_k[static_cast<std::size_t>(k)] - 400) < 97);
    }
  }
  // 0.6 at K = 1: 60 % right-angle turns, 1200 of each of the three (sd 31) and 200 of each of
  // the twelve others (sd 14).
  {
    const auto [per_k, shifts] = counts(1, 0.6, 2);
    std::int64_t right = 0;
    for (int k = 1; k <= 15; ++k) {
      const std::int64_t n = per_k[static_cast<std::size_t>(k)];
      INFO("k = " << k << ": " << n);
      CHECK(std::abs(n - (isRight(k) ? 1200 : 200)) < (isRight(k) ? 155 : 70));
      if (isRight(k)) right += n;
    }
    CHECK(std::abs(right - 3600) < 190);  // sd 38
  }
  // The default at K = 2 is sampling without replacement: both copies right-angle turns with
  // probability 3/15 * 2/14 = 1/35 (171 of 6000, sd 13).
  {
    const auto [per_k, shifts] = counts(2, kUniformRightAngleShare, 3);
    std::int64_t both = 0;
    for (std::int64_t b = 0; b < B; ++b)
      both += isRight(shifts[b][0].item<std::int64_t>()) && isRight(shifts[b][1].item<std::int64_t>());
    CHECK(std::abs(both - 171) < 65);
  }
  // Share 1: the three right-angle turns first, in some order, then the others; share 0: none
  // of them until the twelve others are used up. The turns stay distinct.
  const auto sortedRow = [](const torch::Tensor& shifts, std::int64_t b) {
    const torch::Tensor s = std::get<0>(shifts[b].sort());
    return std::vector<std::int64_t>(s.data_ptr<std::int64_t>(), s.data_ptr<std::int64_t>() + s.numel());
  };
  const std::int64_t few = 50;
  const torch::Tensor g = ground.narrow(0, 0, few);
  Pcg32 rng(4, 1);
  const OrientationNegatives all_right = orientationNegatives(g, 3, rng, 1.0);
  const OrientationNegatives four = orientationNegatives(g, 4, rng, 1.0);
  const OrientationNegatives none = orientationNegatives(g, 12, rng, 0.0);
  const OrientationNegatives thirteen = orientationNegatives(g, 13, rng, 0.0);
  for (std::int64_t b = 0; b < few; ++b) {
    INFO("sample " << b);
    CHECK(sortedRow(all_right.shifts, b) == std::vector<std::int64_t>{4, 8, 12});
    const auto f = sortedRow(four.shifts, b);
    CHECK(std::set<std::int64_t>(f.begin(), f.end()).size() == 4);
    CHECK(std::count_if(f.begin(), f.end(), isRight) == 3);
    const auto n12 = sortedRow(none.shifts, b);
    CHECK(n12 == std::vector<std::int64_t>{1, 2, 3, 5, 6, 7, 9, 10, 11, 13, 14, 15});
    const auto n13 = sortedRow(thirteen.shifts, b);
    CHECK(std::set<std::int64_t>(n13.begin(), n13.end()).size() == 13);
    CHECK(std::count_if(n13.begin(), n13.end(), isRight) == 1);
  }
  CHECK_THROWS_WITH(orientationNegatives(g, 1, rng, 1.5), Catch::Contains("right-angle share must be within 0 .. 1"));
  CHECK_THROWS_WITH(orientationNegatives(g, 1, rng, std::nan("")), Catch::Contains("within 0 .. 1"));
}

TEST_CASE("model: R ground images per satellite patch score as R separate pairs") {
  torch::manual_seed(5);
  for (Fusion f : {Fusion::kSM, Fusion::kSMG}) {
    INFO("fusion " << fusionName(f));
    CrossViewNet net(small(128, 4, f));
    net->eval();
    torch::NoGradGuard ng;
    const torch::Tensor sat = torch::randn({2, 3, 128, 128}), ground = torch::randn({6, 3, 64, 128});
    const NetOutput joint = net->forward(ground, sat);  // rows 0..2 with patch 0, 3..5 with patch 1
    REQUIRE(joint.logits.sizes().vec() == std::vector<std::int64_t>{6, 128, 128});
    REQUIRE(joint.matching.sizes().vec() == std::vector<std::int64_t>{6, 4, 4});
    const NetOutput pairs = net->forward(ground, sat.repeat_interleave(3, 0));
    CHECK(torch::allclose(joint.logits, pairs.logits, 1e-4, 1e-4));
    CHECK(torch::allclose(joint.matching, pairs.matching, 1e-5, 1e-5));
    CHECK_FALSE(torch::allclose(joint.logits[0], joint.logits[1]));  // the ground images differ
    CHECK_THROWS_WITH(net->forward(ground.narrow(0, 0, 5), sat), Catch::StartsWith("train: the ground batch (5)"));
  }
}
