#include "cvml/train/model.hpp"

#include <ATen/autocast_mode.h>
#include <dlfcn.h>
#include <malloc.h>

#include <algorithm>
#include <cmath>
#include <functional>

#include "cvml/common/error.hpp"

namespace F = torch::nn::functional;

namespace cvml::train {

Fusion parseFusion(const std::string& s) {
  if (s == "S+M") return Fusion::kSM;
  if (s == "M") return Fusion::kM;
  if (s == "S+G") return Fusion::kSG;
  if (s == "S+M+G") return Fusion::kSMG;
  throw Error("train", "unknown fusion '" + s + "' (S+M | M | S+G | S+M+G)");
}
std::string fusionName(Fusion f) {
  switch (f) {
    case Fusion::kSM:
      return "S+M";
    case Fusion::kM:
      return "M";
    case Fusion::kSG:
      return "S+G";
    case Fusion::kSMG:
      return "S+M+G";
  }
  return "?";
}

Norm parseNorm(const std::string& s) {
  if (s == "none") return Norm::kNone;
  if (s == "batch") return Norm::kBatch;
  throw Error("train", "unknown normalisation '" + s + "' (none | batch)");
}
std::string normName(Norm n) {
  return n == Norm::kBatch ? "batch" : "none";
}

namespace {
bool powerOfTwo(int v) {
  return v > 0 && (v & (v - 1)) == 0;
}
int scaled(int w, double m) {
  return std::max(1, static_cast<int>(std::lround(w * m)));
}
}  // namespace

void ModelOptions::check() const {
  if (satellite_size < 32 || satellite_size % 32 != 0 || satellite_size > 4096)
    throw Error("train", "satellite_size must be a multiple of 32 within 32 .. 4096 px");
  if (!(cells == 1 || cells == 2 || cells == 4 || cells == 8 || cells == 16 || cells == 32))
    throw Error("train", "cells (N) must be 1, 2, 4, 8, 16 or 32");
  if (satellite_stride != 4 && satellite_stride != 8 && satellite_stride != 16)
    throw Error("train", "satellite_stride must be 4, 8 or 16 px");
  if ((satellite_size / satellite_stride) % cells != 0 || !powerOfTwo(satellite_size / cells))
    throw Error("train", "cells (N) must divide satellite_size / satellite_stride (" + std::to_string(satellite_size) +
                             " / " + std::to_string(satellite_stride) +
                             ") and satellite_size / N must be a power of two");
  if (ground_height < 64 || ground_width < 64 || ground_height % 32 != 0 || ground_width % 32 != 0)
    throw Error("train", "the ground image size must be a multiple of 32 px, at least 64");
  if (!(width > 0 && width <= 4)) throw Error("train", "width must be within (0, 4]");
  if (decoder_floor < 1) throw Error("train", "decoder_floor must be >= 1");
  if (ground_every_stage && fusion != Fusion::kSG && fusion != Fusion::kSMG)
    throw Error("train", "ground_every_stage needs a fusion with the ground descriptor (S+G or S+M+G)");
  if (heads < 1 || heads > 64) throw Error("train", "heads must be within 1 .. 64");
  if (!(keep_prob > 0 && keep_prob <= 1)) throw Error("train", "keep_prob must be within (0, 1]");
  if (!(matching_gain > 0 && matching_gain <= 1000)) throw Error("train", "matching_gain must be within (0, 1000]");
  if (output_subpixels != 1 && output_subpixels != 2 && output_subpixels != 4)
    throw Error("train", "output_subpixels must be 1, 2 or 4");
}

namespace {
// True for a 4-D tensor in channels-last (NHWC) strides that is not also NCHW-contiguous (a tensor
// with one channel, or 1 x 1 positions, is both: no layout to respect).
bool channelsLastOnly(const torch::Tensor& x) {
  return x.dim() == 4 && x.is_contiguous(torch::MemoryFormat::ChannelsLast) && !x.is_contiguous();
}

// The transposed conv's weight [Ci, Co, 3, 3] as the 2x2 kernel of upsample2x: [(o, a, b), Ci, di, dj].
// Along each axis the kernel tap of (output phase a, input offset d), (a, d) = (0, 0), (0, 1),
// (1, 0), (1, 1), is 1, none, 2, 0: a 0/1 selection matrix P [4, 3] (a zero row for "none"), so
// the taps are P w P^T. As products, not index_selects: the same values exactly (each a sum of
// one weight and zeros), and a backward of two small matrix products instead of index_add_'s.
torch::Tensor phaseKernel(const torch::Tensor& w) {
  const std::int64_t ci = w.size(0), co = w.size(1);
  const torch::Tensor P =
      torch::tensor({0.f, 1.f, 0.f, 0.f, 0.f, 0.f, 0.f, 0.f, 1.f, 1.f, 0.f, 0.f}, w.options().requires_grad(false))
          .view({4, 3});
  const torch::Tensor k = torch::matmul(torch::matmul(P, w), P.t());  // [Ci, Co, (a, di), (b, dj)]
  return k.view({ci, co, 2, 2, 2, 2}).permute({1, 2, 4, 0, 3, 5}).reshape({co * 4, ci, 2, 2});
}
// [n, 2]: rows 0 .. n - 2 one-hot at column 0, row n - 1 at column 1 (upsample2x's spread of its four
// cases to the n positions of an axis).
torch::Tensor lastRowApart(std::int64_t n, const torch::TensorOptions& options) {
  torch::Tensor e = torch::zeros({n, 2}, options.requires_grad(false));
  e.narrow(0, 0, n - 1).select(1, 0).fill_(1);
  e[n - 1][1] = 1;
  return e;
}
}  // namespace

torch::Tensor upsample2x(const torch::nn::ConvTranspose2d& up, const torch::Tensor& x, const torch::Tensor& constant) {
  const auto& w = up->weight;  // [Ci, Co, 3, 3]
  const std::int64_t cx = x.size(1), cg = constant.defined() ? constant.size(1) : 0;
  if (w.size(0) != cx + cg)
    throw Error("train", "upsample2x: " + std::to_string(cx) + " + " + std::to_string(cg) +
                             " input channels for a transposed conv of " + std::to_string(w.size(0)));
  torch::Tensor k = phaseKernel(w);
  const bool nhwc = x.is_contiguous(torch::MemoryFormat::ChannelsLast);
  torch::Tensor kx = cg > 0 ? k.narrow(1, 0, cx) : k;
  if (nhwc) kx = kx.contiguous(torch::MemoryFormat::ChannelsLast);
  torch::Tensor y = F::conv2d(F::pad(x, F::PadFuncOptions({0, 1, 0, 1})), kx,
                              F::Conv2dFuncOptions().bias(up->bias.unsqueeze(1).expand({w.size(1), 4}).reshape(-1)));
  if (cg > 0) {
    // The constant channels hold one value per sample at every position, so what they add to an
    // output depends only on whether its 2x2 window reaches the zero row below or the zero column
    // right of the input: four cases, the four positions of the same conv on a 2x2 map, spread to
    // the H x W positions (row H - 1 and column W - 1 take the cases with the pad).
    const std::int64_t B = x.size(0), H = x.size(2), W = x.size(3);
    const torch::Tensor four =
        F::conv2d(F::pad(constant.reshape({B, cg, 1, 1}).expand({B, cg, 2, 2}), F::PadFuncOptions({0, 1, 0, 1})),
                  k.narrow(1, cx, cg));  // [B, 4 Co, 2, 2]
    torch::Tensor spread = torch::matmul(torch::matmul(lastRowApart(H, four.options()), four),
                                         lastRowApart(W, four.options()).t());  // [B, 4 Co, H, W]
    if (nhwc) spread = spread.contiguous(torch::MemoryFormat::ChannelsLast);
    y = y + spread;
  }
  return torch::pixel_shuffle(y, 2);
}

torch::Tensor repeatRows(const torch::Tensor& x, const std::vector<std::int64_t>& counts) {
  if (x.dim() < 1 || static_cast<std::int64_t>(counts.size()) != x.size(0) ||
      (!counts.empty() && *std::min_element(counts.begin(), counts.end()) < 1))
    throw Error("train", "repeatRows: one count >= 1 for each of the " + std::to_string(x.dim() < 1 ? 0 : x.size(0)) +
                             " rows, not " + std::to_string(counts.size()) + " counts");
  // A channels-last 4-D x as its NHWC view (row-major), whose rows are contiguous blocks.
  const bool nhwc = channelsLastOnly(x);
  const torch::Tensor v = nhwc ? x.permute({0, 2, 3, 1}) : x;
  std::vector<torch::Tensor> parts;
  for (std::size_t b = 0; b < counts.size();) {
    std::size_t e = b + 1;
    while (e < counts.size() && counts[e] == counts[b]) ++e;
    const std::int64_t n = static_cast<std::int64_t>(e - b), r = counts[b];
    torch::Tensor run = v.narrow(0, static_cast<std::int64_t>(b), n);
    if (r > 1) {
      std::vector<std::int64_t> shape = run.sizes().vec();
      shape.insert(shape.begin() + 1, r);
      std::vector<std::int64_t> flat = run.sizes().vec();
      flat[0] = n * r;
      run = run.unsqueeze(1).expand(shape).reshape(flat);
    }
    parts.push_back(run);
    b = e;
  }
  torch::Tensor out = parts.size() == 1 ? parts[0] : torch::cat(parts, 0);
  return nhwc ? out.permute({0, 3, 1, 2}) : out;
}

namespace {
// Every 4-D parameter (the convolution weights) in `fmt`, in place (optimizers built later see the
// same tensors).
void convertWeights(torch::nn::Module& m, torch::MemoryFormat fmt) {
  torch::NoGradGuard ng;
  for (auto& p : m.parameters())
    if (p.dim() == 4) p.set_data(p.data().contiguous(fmt));
}
torch::MemoryFormat formatOf(bool channels_last) {
  return channels_last ? torch::MemoryFormat::ChannelsLast : torch::MemoryFormat::Contiguous;
}
// Autocast off (CPU and CUDA) for its lifetime, restored after: the float32 parts of a pass under
// Bf16Autocast; their inputs are cast with toFloat. Outside autocast it changes nothing.
class FloatRegion {
 public:
  FloatRegion() : cpu_(at::autocast::is_cpu_enabled()), gpu_(at::autocast::is_enabled()) {
    if (cpu_) at::autocast::set_cpu_enabled(false);
    if (gpu_) at::autocast::set_enabled(false);
  }
  ~FloatRegion() {
    if (cpu_) at::autocast::set_cpu_enabled(true);
    if (gpu_) at::autocast::set_enabled(true);
  }
  FloatRegion(const FloatRegion&) = delete;
  FloatRegion& operator=(const FloatRegion&) = delete;

 private:
  bool cpu_, gpu_;
};
torch::Tensor toFloat(const torch::Tensor& x) {
  return x.scalar_type() == torch::kFloat ? x : x.to(torch::kFloat);
}
}  // namespace

Bf16Autocast::Bf16Autocast(bool on, const torch::Device& device) : on_(on), cuda_(device.is_cuda()) {
  if (!on_) return;
  if (cuda_) {
    was_enabled_ = at::autocast::is_enabled();
    was_dtype_ = at::autocast::get_autocast_gpu_dtype();
    at::autocast::set_autocast_gpu_dtype(at::kBFloat16);
    at::autocast::set_enabled(true);
  } else {
    was_enabled_ = at::autocast::is_cpu_enabled();
    was_dtype_ = at::autocast::get_autocast_cpu_dtype();
    at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
    at::autocast::set_cpu_enabled(true);
  }
  at::autocast::increment_nesting();
}

Bf16Autocast::~Bf16Autocast() {
  if (!on_) return;
  if (cuda_) {
    at::autocast::set_enabled(was_enabled_);
    at::autocast::set_autocast_gpu_dtype(was_dtype_);
  } else {
    at::autocast::set_cpu_enabled(was_enabled_);
    at::autocast::set_autocast_cpu_dtype(was_dtype_);
  }
  if (at::autocast::decrement_nesting() == 0) at::autocast::clear_cache();
}

// ---------------------------------------------------------------- VGG16

const std::vector<int>& Vgg16Impl::torchvisionIndices() {
  static const std::vector<int> kIdx = {0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28};
  return kIdx;
}

Vgg16Impl::Vgg16Impl(double width, double keep_prob, Norm norm, int output_stride)
    : keep_prob_(keep_prob), output_stride_(output_stride) {
  if (output_stride != 4 && output_stride != 8 && output_stride != 16)
    throw Error("train", "the VGG16's output stride must be 4, 8 or 16 px, not " + std::to_string(output_stride));
  for (int w : {64, 128, 256, 512, 512}) widths_.push_back(scaled(w, width));
  const int per_block[5] = {2, 2, 3, 3, 3};
  int in = 3;
  for (int b = 0; b < 5; ++b)
    for (int j = 0; j < per_block[b]; ++j) {
      // Block b runs at stride 2^b in VGG16; where its pool is dropped, a dilation of the ratio.
      const int dilation = std::max(1, (1 << b) / output_stride);
      auto conv = register_module(
          "conv" + std::to_string(b + 1) + "_" + std::to_string(j + 1),
          torch::nn::Conv2d(torch::nn::Conv2dOptions(in, widths_[b], 3).padding(dilation).dilation(dilation)));
      convs.push_back(conv);
      if (norm == Norm::kBatch)
        norms.push_back(register_module("norm" + std::to_string(b + 1) + "_" + std::to_string(j + 1),
                                        torch::nn::BatchNorm2d(widths_[b])));
      in = widths_[b];
    }
}

namespace {
// Below this many channels a channels-last BatchNorm runs in NCHW (normRelu below). Forward +
// backward in bfloat16 on the 2-core AMD EPYC VM of README's 2026-12-21 figures, LibTorch 1.13:
// [8, 8, 128, 128] 4.8 ms channels-last against 0.45 ms NCHW; [8, 16, 64, 64] 0.40 ms
// channels-last (the slow path is below 16 channels only).
constexpr std::int64_t kChannelsLastNormMinChannels = 16;

// relu(norm(x)), or relu(x) where norm is null; the encoders' and the decoder stages' one path. A
// channels-last x under kChannelsLastNormMinChannels channels (block 1 at width 1/8, decoder
// stages at decoder_floor 8) is normalised as an NCHW copy and returned channels-last, as it came.
torch::Tensor normRelu(torch::nn::BatchNorm2d& norm, const torch::Tensor& x) {
  if (!norm) return torch::relu(x);
  if (x.size(1) < kChannelsLastNormMinChannels && channelsLastOnly(x))
    return torch::relu(norm->forward(x.contiguous())).contiguous(torch::MemoryFormat::ChannelsLast);
  return torch::relu(norm->forward(x));
}
}  // namespace

Vgg16Features Vgg16Impl::forward(const torch::Tensor& input) {
  Vgg16Features f;
  torch::Tensor x = input;
  const int per_block[5] = {2, 2, 3, 3, 3};
  std::size_t c = 0;
  torch::Tensor* out[5] = {&f.conv1_2, &f.conv2_2, &f.conv3_3, &f.conv4_3, &f.conv5_3};
  for (int b = 0; b < 5; ++b) {
    if (b > 0 && (1 << b) <= output_stride_) x = F::max_pool2d(x, F::MaxPool2dFuncOptions(2));
    for (int j = 0; j < per_block[b]; ++j, ++c) {
      x = convs[c]->forward(x);
      x = norms.empty() ? torch::relu(x) : normRelu(norms[c], x);
    }
    if (b >= 3 && keep_prob_ < 1) x = torch::dropout(x, 1 - keep_prob_, is_training());
    *out[b] = x;
  }
  return f;
}

// ---------------------------------------------------------------- SAFA

SafaImpl::SafaImpl(int positions, int heads, Pool pool) : positions_(positions), heads_(heads), pool_(pool) {
  const int hidden = std::max(1, positions / 2);
  w1 = register_parameter("w1", torch::empty({heads, hidden, positions}));
  b1 = register_parameter("b1", torch::empty({heads, hidden}));
  w2 = register_parameter("w2", torch::empty({heads, positions, hidden}));
  b2 = register_parameter("b2", torch::empty({heads, positions}));
  torch::NoGradGuard no_grad;
  w1.normal_(0, 0.005);
  w2.normal_(0, 0.005);
  b1.fill_(0.1);
  b2.fill_(0.1);
}

torch::Tensor SafaImpl::forward(const torch::Tensor& x) {
  const auto B = x.size(0), C = x.size(1);
  const torch::Tensor flat = x.flatten(2);  // [B, C, hw]
  if (flat.size(2) != positions_)
    throw Error("train",
                "SAFA built for " + std::to_string(positions_) + " positions got " + std::to_string(flat.size(2)));
  const torch::Tensor stat = pool_ == Pool::kMean ? flat.mean(1) : std::get<0>(flat.max(1));  // [B, hw]
  const torch::Tensor a1 = torch::einsum("bp,kqp->bkq", {stat, w1}) + b1;                     // [B, H, hw/2]
  const torch::Tensor a2 = torch::einsum("bkq,kpq->bkp", {a1, w2}) + b2;                      // [B, H, hw]
  return torch::einsum("bcp,bkp->bkc", {flat, a2}).reshape({B, heads_ * C});
}

// ---------------------------------------------------------------- the paper's network

CrossViewNetImpl::CrossViewNetImpl(const ModelOptions& options) : o_(options) {
  o_.check();
  vgg_ground = register_module("vgg_ground", Vgg16(o_.width, o_.keep_prob, o_.encoder_norm));
  vgg_sat = register_module("vgg_sat", Vgg16(o_.width, o_.keep_prob, o_.encoder_norm, o_.satellite_stride));
  const auto& w = vgg_sat->widths();
  const int C5 = w[4], D = o_.heads * C5;
  const int ground_stride = o_.ground_pool ? 32 : 16;
  safa_ground = register_module(
      "safa_ground",
      Safa((o_.ground_height / ground_stride) * (o_.ground_width / ground_stride), o_.heads, SafaImpl::Pool::kMean));
  const int cell = o_.satellite_size / o_.satellite_stride / o_.cells;
  safa_sat = register_module("safa_sat", Safa(cell * cell, o_.heads, SafaImpl::Pool::kMean));
  int in = 0;
  switch (o_.fusion) {
    case Fusion::kSM:
      in = D + 1;
      break;
    case Fusion::kM:
      in = 1;
      break;
    case Fusion::kSG:
      in = 2 * D;
      break;
    case Fusion::kSMG:
      in = 2 * D + 1;
      break;
  }
  const int n_stages = static_cast<int>(std::lround(std::log2(o_.satellite_size / o_.cells)));
  const auto dec = [&](int v) { return std::max(o_.decoder_floor, scaled(v, o_.width)); };
  for (int s = 0; s < n_stages; ++s) {
    const int level = n_stages - 1 - s;  // the stage's output is L / 2^level per side
    int a, b, c;
    if (level >= 5)
      a = dec(1024), b = c = dec(512);
    else
      a = b = c = dec(16 << level);
    Stage st;
    // The skip of output scale L / 2^level is the block whose output has that scale: conv1_2 ..
    // conv5_3 at L .. L/16, but at satellite_stride 8 conv5_3 shares L/8 with conv4_3 (the skip
    // there) and nothing is at L/16; at 4 conv3_3 .. conv5_3 share L/4 (conv3_3 the skip) and
    // nothing is at L/8 or L/16.
    st.skip = (1 << level) <= o_.satellite_stride ? level : -1;
    const int skip_ch = st.skip >= 0 ? w[static_cast<std::size_t>(st.skip)] : 0;
    if (level == 0) c = o_.output_subpixels * o_.output_subpixels;
    const std::string name = "stage" + std::to_string(s);
    st.up = register_module(
        name + "_up",
        torch::nn::ConvTranspose2d(torch::nn::ConvTranspose2dOptions(in, a, 3).stride(2).padding(1).output_padding(1)));
    st.conv1 =
        register_module(name + "_conv1", torch::nn::Conv2d(torch::nn::Conv2dOptions(a + skip_ch, b, 3).padding(1)));
    const int match_ch = o_.matching_every_stage ? 1 : 0;
    st.conv2 =
        register_module(name + "_conv2", torch::nn::Conv2d(torch::nn::Conv2dOptions(b + match_ch, c, 3).padding(1)));
    // Zeros, drawn from no generator: the other modules' weights stay those of the same seed
    // without the option.
    if (o_.ground_every_stage && s > 0) st.ground = register_parameter(name + "_ground", torch::zeros({b, D}));
    // P_s: N(0, 1), drawn by initialise() after every conv (the convs' draws already differ from
    // the plain network's: conv2 takes one more channel).
    if (o_.matching_every_stage) st.match = register_parameter(name + "_match", torch::zeros({b, D}));
    if (o_.decoder_norm == Norm::kBatch) {
      st.norm1 = register_module(name + "_norm1", torch::nn::BatchNorm2d(b));
      if (level > 0) st.norm2 = register_module(name + "_norm2", torch::nn::BatchNorm2d(c));
    }
    stages.push_back(st);
    in = c;
  }
  initialise();
}

void CrossViewNetImpl::setChannelsLast(bool on) {
  channels_last_ = on;
  convertWeights(*this, formatOf(on));
}

void CrossViewNetImpl::initialise() {
  torch::NoGradGuard no_grad;
  for (auto& m : modules(false)) {
    if (auto* conv = m->as<torch::nn::Conv2dImpl>()) {
      torch::nn::init::kaiming_normal_(conv->weight, 0, torch::kFanIn, torch::kReLU);
      conv->bias.zero_();
    } else if (auto* up = m->as<torch::nn::ConvTranspose2dImpl>()) {
      torch::nn::init::kaiming_normal_(up->weight, 0, torch::kFanIn, torch::kReLU);
      up->bias.zero_();
    } else if (auto* safa = m->as<SafaImpl>()) {
      safa->w1.normal_(0, 0.005);
      safa->w2.normal_(0, 0.005);
      safa->b1.fill_(0.1);
      safa->b2.fill_(0.1);
    }
  }
  for (auto& st : stages)
    if (st.ground.defined()) st.ground.zero_();
  for (auto& st : stages)
    if (st.match.defined()) st.match.normal_(0, 1);
}

NetOutput CrossViewNetImpl::forward(const torch::Tensor& ground, const torch::Tensor& satellite) {
  const auto B = satellite.size(0);
  if (B < 1 || ground.size(0) % B != 0)
    throw Error("train", "the ground batch (" + std::to_string(ground.size(0)) +
                             ") must be a multiple of the satellite batch (" + std::to_string(B) + ")");
  return forward(ground, satellite, std::vector<std::int64_t>(static_cast<std::size_t>(B), ground.size(0) / B));
}

NetOutput CrossViewNetImpl::forward(const torch::Tensor& ground, const torch::Tensor& satellite,
                                    const std::vector<std::int64_t>& rows_per_patch) {
  const auto B = satellite.size(0);
  std::int64_t RB = 0;
  for (const std::int64_t r : rows_per_patch) RB += r;
  if (B < 1 || static_cast<std::int64_t>(rows_per_patch.size()) != B ||
      *std::min_element(rows_per_patch.begin(), rows_per_patch.end()) < 1 || ground.size(0) != RB)
    throw Error("train",
                "the ground batch (" + std::to_string(ground.size(0)) +
                    " rows) must be the sum of the ground rows per patch, each >= 1, one count for each of the " +
                    std::to_string(B) + " satellite patches");
  const bool uniform =
      std::adjacent_find(rows_per_patch.begin(), rows_per_patch.end(), std::not_equal_to<>()) == rows_per_patch.end();
  const std::int64_t R = uniform ? rows_per_patch[0] : 0;  // ground images per patch; 0: they differ
  // Patch b's rows, repeated for its ground images (row order of the ground batch), in x's format.
  const auto perGround = [&](const torch::Tensor& x) { return R == 1 ? x : repeatRows(x, rows_per_patch); };
  if (ground.size(2) != o_.ground_height || ground.size(3) != o_.ground_width ||
      satellite.size(2) != o_.satellite_size || satellite.size(3) != o_.satellite_size)
    throw Error("train", "input sizes differ from the model's (ground " + std::to_string(o_.ground_height) + " x " +
                             std::to_string(o_.ground_width) + ", satellite " + std::to_string(o_.satellite_size) +
                             ")");
  const torch::MemoryFormat fmt = formatOf(channels_last_);
  const Vgg16Features g = vgg_ground->forward(ground.contiguous(fmt));
  const Vgg16Features s = vgg_sat->forward(satellite.contiguous(fmt));
  const auto C = s.conv5_3.size(1), N = static_cast<std::int64_t>(o_.cells), cell = s.conv5_3.size(2) / N;
  NetOutput out;
  torch::Tensor gd, sd;  // [RB, D], [RB, N, N, D]
  {
    // The descriptors and their matching in float32 (under Bf16Autocast the cosines would be
    // rounded by ~0.4 %, 0.04 after the matching loss's temperature of 0.1).
    const FloatRegion fp32;
    const torch::Tensor g5 = toFloat(o_.ground_pool ? F::max_pool2d(g.conv5_3, F::MaxPool2dFuncOptions(2)) : g.conv5_3);
    gd = F::normalize(safa_ground->forward(g5), F::NormalizeFuncOptions().dim(1));
    const torch::Tensor cells = toFloat(s.conv5_3)
                                    .view({B, C, N, cell, N, cell})
                                    .permute({0, 2, 4, 1, 3, 5})
                                    .reshape({B * N * N, C, cell, cell});
    sd = F::normalize(safa_sat->forward(cells), F::NormalizeFuncOptions().dim(1)).view({B, N, N, -1});
    // More than one ground image per patch: each patch's features computed once, then one copy per
    // ground image, here and at the decoder's skips.
    sd = perGround(sd);
    out.matching = torch::einsum("bd,bijd->bij", {gd, sd});
  }
  // The fused N x N input: cell descriptors, M, and (S+G, S+M+G) the ground descriptor at every
  // cell, the last in that channel order. The ground descriptor's channels are the same at every
  // cell: the first stage takes them as upsample2x's constant channels (the same result as
  // concatenating them, at a 2 x 2 map's cost).
  // Built channels-last ([RB, N, N, channels], concatenated along the last dim, then viewed as
  // [RB, channels, N, N]): sd is laid out so already, whereas concatenating its NCHW view with the
  // 1-channel M gives an NCHW map (LibTorch takes a 1-channel tensor for NCHW), two transposing
  // copies of the RB x 513 x N x N map forward and two backward (op profile, README 2026-12-21).
  std::vector<torch::Tensor> parts;
  if (o_.fusion != Fusion::kM) parts.push_back(sd);
  if (o_.fusion != Fusion::kSG)
    parts.push_back(o_.matching_gain == 1 ? out.matching.unsqueeze(3) : out.matching.unsqueeze(3) * o_.matching_gain);
  const torch::Tensor ground_channels = o_.fusion == Fusion::kSG || o_.fusion == Fusion::kSMG ? gd : torch::Tensor();
  torch::Tensor x = (parts.size() == 1 ? parts[0] : torch::cat(parts, 3)).permute({0, 3, 1, 2}).contiguous(fmt);
  const torch::Tensor* skips[5] = {&s.conv1_2, &s.conv2_2, &s.conv3_3, &s.conv4_3, &s.conv5_3};
  for (std::size_t i = 0; i < stages.size(); ++i) {
    Stage& st = stages[i];
    x = torch::relu(upsample2x(st.up, x, i == 0 ? ground_channels : torch::Tensor()));
    if (st.skip >= 0) x = torch::cat({x, perGround(*skips[st.skip]).contiguous(fmt)}, 1);
    x = st.conv1->forward(x);
    // ground_every_stage: W_s g per ground row as a per-channel shift ([RB, b, 1, 1] broadcast;
    // in x's dtype, so bfloat16 activations under Bf16Autocast stay bfloat16).
    if (st.ground.defined()) x = x + torch::matmul(gd, st.ground.t()).to(x.scalar_type()).unsqueeze(2).unsqueeze(3);
    x = normRelu(st.norm1, x);
    if (st.match.defined()) {
      // matching_every_stage: cos(x[:, :, i, j], P_s g) per position, in float32, as one more channel.
      torch::Tensor score;
      {
        const FloatRegion fp32;
        const torch::Tensor q = F::normalize(torch::matmul(gd, st.match.t()), F::NormalizeFuncOptions().dim(1));
        score = (F::normalize(toFloat(x), F::NormalizeFuncOptions().dim(1)) * q.unsqueeze(2).unsqueeze(3)).sum(1, true);
      }
      x = torch::cat({x, score.to(x.scalar_type())}, 1).contiguous(fmt);
    }
    if (i + 1 < stages.size()) {
      x = normRelu(st.norm2, st.conv2->forward(x));
    } else {
      const FloatRegion fp32;  // the output conv (1 channel, the logits) in float32
      x = st.conv2->forward(toFloat(x));
    }
  }
  if (o_.output_subpixels > 1) x = torch::pixel_shuffle(x, o_.output_subpixels);
  out.logits = x.squeeze(1);
  out.ground = gd;
  return out;
}

// ---------------------------------------------------------------- CVR

CvrNetImpl::CvrNetImpl(const ModelOptions& options) : o_(options) {
  o_.check();
  vgg_ground = register_module("vgg_ground", Vgg16(o_.width, o_.keep_prob, o_.encoder_norm));
  vgg_sat = register_module("vgg_sat", Vgg16(o_.width, o_.keep_prob, o_.encoder_norm));
  const int D = o_.heads * vgg_sat->widths()[4];
  safa_ground = register_module("safa_ground",
                                Safa((o_.ground_height / 32) * (o_.ground_width / 32), o_.heads, SafaImpl::Pool::kMax));
  safa_sat = register_module("safa_sat",
                             Safa((o_.satellite_size / 32) * (o_.satellite_size / 32), o_.heads, SafaImpl::Pool::kMax));
  fc1 = register_module("fc1", torch::nn::Linear(2 * D, std::max(o_.decoder_floor, scaled(512, o_.width))));
  fc2 = register_module("fc2", torch::nn::Linear(std::max(o_.decoder_floor, scaled(512, o_.width)), 2));
  initialise();
}

void CvrNetImpl::initialise() {
  torch::NoGradGuard no_grad;
  for (auto& m : modules(false))
    if (auto* conv = m->as<torch::nn::Conv2dImpl>()) {
      torch::nn::init::kaiming_normal_(conv->weight, 0, torch::kFanIn, torch::kReLU);
      conv->bias.zero_();
    }
}

void CvrNetImpl::setChannelsLast(bool on) {
  channels_last_ = on;
  convertWeights(*this, formatOf(on));
}

torch::Tensor CvrNetImpl::forward(const torch::Tensor& ground, const torch::Tensor& satellite) {
  const auto pool = F::MaxPool2dFuncOptions(2);
  const torch::MemoryFormat fmt = formatOf(channels_last_);
  const torch::Tensor g5 = vgg_ground->forward(ground.contiguous(fmt)).conv5_3;
  const torch::Tensor s5 = vgg_sat->forward(satellite.contiguous(fmt)).conv5_3;
  const FloatRegion fp32;  // descriptors and regression in float32 (Bf16Autocast)
  const torch::Tensor g =
      F::normalize(safa_ground->forward(F::max_pool2d(toFloat(g5), pool)), F::NormalizeFuncOptions().dim(1));
  const torch::Tensor s =
      F::normalize(safa_sat->forward(F::max_pool2d(toFloat(s5), pool)), F::NormalizeFuncOptions().dim(1));
  return fc2->forward(torch::relu(fc1->forward(torch::cat({g, s}, 1))));
}

std::int64_t parameterCount(const torch::nn::Module& m) {
  std::int64_t n = 0;
  for (const auto& p : m.parameters()) n += p.numel();
  return n;
}

}  // namespace cvml::train

namespace cvml::train {

std::string tuneCpuRuntime() {
  std::string out;
  const bool m = mallopt(M_MMAP_THRESHOLD, 32 << 20) == 1 && mallopt(M_TRIM_THRESHOLD, 1 << 30) == 1 &&
                 mallopt(M_TOP_PAD, 64 << 20) == 1;
  out += m ? "malloc keeps freed memory" : "malloc settings refused";
  using SetThreads = void (*)(int);
  if (const auto set = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) {
    set(1);
    out += ", OpenBLAS single-threaded";
  }
  return out;
}

}  // namespace cvml::train
