#pragma once
// The networks of Xia, Booij, Manfredi, Kooij, "Visual Cross-View Metric Localization with Dense
// Uncertainty Estimates" (ECCV 2022): the paper's model (Sec. 3.2) and the CVR regression baseline
// (Sec. 3.1, after VIGOR's CVR), in LibTorch.
//
// Tensors: images NCHW float32, normalised (see loader/datasets.hpp); ground [B, 3, Hg, Wg],
// satellite [B, 3, L, L]. Outputs in the satellite's pixel frame (x right, y down, cell (i, j) =
// row i, column j, centre at (j + 0.5, i + 0.5)).
//
// CrossViewNet, at the defaults (L = 512, N = 8, ground 320 x 640: 79,696,881 parameters):
//   encoders  two VGG16 conv stacks conv1_1 .. conv5_3 (3x3, ReLU; 2x2 max pools between blocks;
//             not shared); dropout (keep 0.8) on the conv4 and conv5 block outputs in training;
//             encoder_norm = batch (not the paper's): a BatchNorm2d between each conv and its ReLU;
//   ground    conv5_3 -> 2x2 max pool -> SAFA (8 heads) -> 8 * 512 = 4096-d, L2-normalised (without
//             the pool when ground_pool is false: SAFA over every conv5_3 position);
//   satellite conv5_3 (L/16 per side) cut into N x N cells; ONE SAFA (8 heads) shared by all cells
//             -> N x N x 4096, each L2-normalised; satellite_stride = 8 (not the paper's): the
//             satellite encoder skips its pool4 and dilates its conv5 block by 2 (DeepLab's atrous
//             VGG16: the same weights, a receptive field of 188 px against 196), so conv5_3 is L/8
//             per side and N can be L/8 (one conv5_3 position per cell, cells half as wide);
//             satellite_stride = 4: pool3 skipped too, conv4 dilated by 2 and conv5 by 4, N = L/4;
//   matching  M[i, j] = cosine similarity of the ground descriptor and cell (i, j): N x N;
//   fusion    S+M (default): cell descriptors and M, 4097 channels at N x N; M: M alone; S+G: cell
//             descriptors and the ground descriptor; S+M+G: all three; M enters the decoder times
//             matching_gain (1, the paper's, by default; not the matching loss's M);
//   decoder   log2(L / N) stages, each a 3x3 stride-2 transposed conv (padding 1, output padding 1:
//             exactly doubling; computed as upsample2x below) and two 3x3 convs; a stage whose output is L/16, L/8,
//             L/4, L/2, L per side first concatenates the satellite's conv5_3, conv4_3, conv3_3, conv2_2, conv1_2
//             (at satellite_stride s only the stages whose output is L/s or finer have a skip: the first
//             block at that scale, conv4_3 at L/8 for s = 8, conv3_3 at L/4 for s = 4).
//             Widths by output scale: L/32 and coarser 1024 -> 512 -> 512, L/16 256, L/8 128, L/4 64, L/2 32, L 16 ->
//             16 -> 1. ReLU after every conv but the last. ground_every_stage (not the paper's;
//             fusions with G): every stage after the first adds W_s g to its first conv's output,
//             g the ground descriptor and W_s [conv1's width, D] learned (zero at initialisation,
//             so the network starts as without it): a per-channel shift, the same at every
//             position, as if g were also constant input channels of that conv (but at the map's
//             borders, where zero padding drops taps). matching_every_stage (not the paper's;
//             the multi-level matching of Xia et al.'s CCVPE, 2023): every stage appends to its
//             first conv's activations (after its norm and ReLU, b channels) one channel, their
//             cosine similarity at each position with P_s g (P_s [b, D] learned, N(0, 1) at
//             initialisation; the cosine ignores its scale), so its second conv takes b + 1
//             channels: a matching score at every scale down to L, not only M at N x N; computed
//             in float32. decoder_norm = batch (not the paper's):
//             a BatchNorm2d between each decoder conv but the last and its ReLU (the conv's bias
//             then redundant but kept, so names stay); none (default) is the paper's decoder.
//   output    logits [B, L, L]; the heat map is their softmax over all L * L cells. output_subpixels
//             k > 1 (not the paper's): the last conv gives k * k channels, rearranged (pixel
//             shuffle, Shi et al., "Real-time single image and video super-resolution using an
//             efficient sub-pixel convolutional neural network", CVPR 2016) into a map of kL x kL
//             cells of 1 / k satellite px, channel a k + b of position (i, j) becoming cell
//             (k i + a, k j + b): a finer map for the price of k * k - 1 more output channels.
//             Positions stay in satellite pixels outside the network (a cell's centre is
//             ((j + 0.5) / k, (i + 0.5) / k) px); the trainer and cvml-eval scale cameras by k
//             into the map's cells and metres per cell by 1 / k.
// SAFA (spatial-aware feature aggregation, Shi et al. 2019): per head k, an attention map over
// the h * w positions from the features' channel MEAN through FC (hw -> hw/2) and FC (hw/2 -> hw),
// no activation between; the head's descriptor is the attention-weighted sum of the features;
// heads are concatenated head-major ([head0's C values, head1's C, ...]).
//
// Parameter names (state dicts): vgg_ground / vgg_sat "convK_J.weight|bias" (K block, J layer; with
// encoder_norm = batch also "normK_J.weight|bias|running_mean|running_var|num_batches_tracked"),
// safa_ground / safa_sat "w1" [heads, hw/2, hw], "b1" [heads, hw/2], "w2" [heads, hw, hw/2],
// "b2" [heads, hw], decoder "stageS_up|stageS_conv1|stageS_conv2.weight|bias" (S from 0, coarse to fine),
// with ground_every_stage "stageS_ground" [conv1's width, D] (S from 1), with matching_every_stage
// "stageS_match" [conv1's width, D] (S from 0) and, with decoder_norm =
// batch, "stageS_norm1|stageS_norm2.weight|bias|running_mean|running_var|num_batches_tracked".

#include <torch/torch.h>

#include <string>
#include <vector>

namespace cvml::train {

enum class Fusion { kSM, kM, kSG, kSMG };
enum class Norm { kNone, kBatch };
Norm parseNorm(const std::string& s);  // "none" | "batch"
std::string normName(Norm n);
Fusion parseFusion(const std::string& s);  // "S+M" | "M" | "S+G" | "S+M+G"
std::string fusionName(Fusion f);

struct ModelOptions {
  int satellite_size = 512;  // L: satellite input and heat-map side, px (a multiple of 16 * ... see check)
  int cells = 8;             // N: satellite descriptors per side; 1, 2, 4, 8, 16 or 32 (must divide
                             // L / satellite_stride)
  // The satellite conv5_3's stride, px: 16 (VGG16's, the paper's), 8 (pool4 skipped, conv5 dilated
  // by 2; see the header comment) or 4 (pool3 and pool4 skipped, conv4 dilated by 2, conv5 by 4:
  // N = L / 4, e.g. 32 at L = 128). The paper's network only: CVR keeps VGG16 as it is.
  int satellite_stride = 16;
  int ground_height = 320;  // ground input, px (multiples of 32)
  int ground_width = 640;
  Fusion fusion = Fusion::kSM;
  double width = 1.0;      // multiplier of every VGG and decoder width (CPU runs: e.g. 0.125)
  int decoder_floor = 16;  // minimum decoder width after the multiplier (the output conv stays 1)
  // The 2x2 max pool between the ground's conv5_3 and SAFA (the seed's). false: SAFA attends over
  // all Hg/16 x Wg/16 conv5_3 positions, twice the bearing resolution (CVR keeps its pool).
  bool ground_pool = true;
  // The ground descriptor at every decoder stage, not only the first's input (see the header
  // comment); needs a fusion with G (S+G or S+M+G). false is the paper's decoder.
  bool ground_every_stage = false;
  // A matching score against the ground descriptor at every decoder stage (see the header
  // comment); any fusion. false is the paper's decoder.
  bool matching_every_stage = false;
  // Normalisation between the decoder's convs and their ReLUs (see the header comment).
  Norm decoder_norm = Norm::kNone;
  // Normalisation in both VGG16 encoders (both networks'): kBatch puts a BatchNorm2d between every
  // conv and its ReLU, as torchvision's vgg16_bn; kNone (default) is the paper's VGG16.
  Norm encoder_norm = Norm::kNone;
  // The factor on M where it enters the decoder (fusions with M; the matching loss sees M itself).
  // Under Adam a weight travels about lr per step whatever its input's scale, so a gain g is the
  // paper's network with the decoder's weights on M starting g times larger and moving g times
  // faster. 1 is the paper's network. (g = 10 did not shorten the learning benchmark's plateau:
  // README, "Learning benchmark".)
  double matching_gain = 1;
  // k: the heat map's cells per satellite pixel along each axis, 1 (the paper's), 2 or 4 (see the
  // header comment); the map is k L x k L, a cell 1 / k px wide.
  int output_subpixels = 1;
  int heads = 8;           // SAFA heads
  double keep_prob = 0.8;  // dropout keep probability on the conv4 / conv5 block outputs (training)
  void check() const;      // throws cvml::Error("train", ...) naming the violated constraint
};

// VGG16's convolutional part up to conv5_3 (+ ReLU), returning every block's last feature map.
struct Vgg16Features {
  torch::Tensor conv1_2, conv2_2, conv3_3, conv4_3, conv5_3;
};
class Vgg16Impl : public torch::nn::Module {
 public:
  // norm = kBatch: a BatchNorm2d between every conv and its ReLU (torchvision's vgg16_bn layout).
  // output_stride: conv5_3's stride, px. 16 is VGG16's. 8: no max pool before block 5 and its
  // three convs dilated by 2 (padding 2), so that the dilation makes up for the missing pool:
  // nearly VGG16's receptive field, 188 px against 196 (DeepLab v2's conversion). 4: no pool before
  // blocks 4 and 5 either, block 4 dilated by 2 and block 5 by 4 (conv3_3 .. conv5_3 all at
  // stride 4; receptive field 184 px). The parameters and their names are the same at every
  // stride; any other stride throws.
  Vgg16Impl(double width, double keep_prob, Norm norm = Norm::kNone, int output_stride = 16);
  Vgg16Features forward(const torch::Tensor& x);
  // Block widths after the multiplier: {64, 128, 256, 512, 512} * width.
  const std::vector<int>& widths() const { return widths_; }
  // The torchvision "features.N" index of each conv, in order conv1_1 .. conv5_3.
  static const std::vector<int>& torchvisionIndices();
  std::vector<torch::nn::Conv2d> convs;       // conv1_1 .. conv5_3
  std::vector<torch::nn::BatchNorm2d> norms;  // norm1_1 .. norm5_3 with Norm::kBatch; empty otherwise

 private:
  std::vector<int> widths_;
  double keep_prob_;
  int output_stride_;
};
TORCH_MODULE(Vgg16);

class SafaImpl : public torch::nn::Module {
 public:
  enum class Pool { kMean, kMax };  // channel statistic the attention is computed from
  SafaImpl(int positions, int heads, Pool pool);
  // x [B, C, h, w] with h * w == positions -> [B, heads * C] (not normalised).
  torch::Tensor forward(const torch::Tensor& x);
  torch::Tensor w1, b1, w2, b2;

 private:
  int positions_, heads_;
  Pool pool_;
};
TORCH_MODULE(Safa);

struct NetOutput {
  torch::Tensor logits;    // [B, k L, k L] (k = output_subpixels; L x L at the paper's k = 1)
  torch::Tensor matching;  // [B, N, N] cosine similarities
  torch::Tensor ground;    // [B, D] the ground descriptors (L2-normalised; matching is their cosines)
};

class CrossViewNetImpl : public torch::nn::Module {
 public:
  explicit CrossViewNetImpl(const ModelOptions& options);
  // ground [R B, 3, Hg, Wg], satellite [B, 3, L, L]: R ground images per satellite patch (R >= 1;
  // rows b R .. b R + R - 1 go with patch b, whose features are computed once) -> outputs of R B
  // rows in the ground's order. R = 1 is the plain pairing.
  NetOutput forward(const torch::Tensor& ground, const torch::Tensor& satellite);
  // The same with a ground-image count per patch: rows_per_patch[b] >= 1 ground rows go with patch
  // b, in patch order (ground has their sum of rows; outputs too, in the ground's order). Where the
  // counts are all equal this is the forward above.
  NetOutput forward(const torch::Tensor& ground, const torch::Tensor& satellite,
                    const std::vector<std::int64_t>& rows_per_patch);
  const ModelOptions& options() const { return o_; }
  // Convolutions on channels-last (NHWC) weights and activations: the same function up to float
  // rounding; see setChannelsLast below. Call after to(device).
  void setChannelsLast(bool on);
  // He (Kaiming normal, fan-in, ReLU gain) for every conv and transposed conv, zero biases; SAFA
  // weights N(0, 0.005), biases 0.1 (VIGOR's SAFA initialisation); ground_every_stage's W_s zero;
  // matching_every_stage's P_s N(0, 1), drawn after every conv's weights.
  // Deterministic given the torch::manual_seed set before construction.
  void initialise();

  Vgg16 vgg_ground{nullptr}, vgg_sat{nullptr};
  Safa safa_ground{nullptr}, safa_sat{nullptr};
  struct Stage {
    torch::nn::ConvTranspose2d up{nullptr};
    torch::nn::Conv2d conv1{nullptr}, conv2{nullptr};
    // decoder_norm = batch: after conv1 and (but in the last stage) conv2; null otherwise.
    torch::nn::BatchNorm2d norm1{nullptr}, norm2{nullptr};
    int skip = -1;  // 0 = conv1_2 ... 4 = conv5_3, -1 = none
    // ground_every_stage, stages after the first: W_s [conv1's out channels, D]; undefined otherwise.
    torch::Tensor ground;
    // matching_every_stage: P_s [conv1's out channels, D]; undefined otherwise.
    torch::Tensor match;
  };
  std::vector<Stage> stages;

 private:
  ModelOptions o_;
  bool channels_last_ = false;
};
TORCH_MODULE(CrossViewNet);

// CVR (VIGOR's regression baseline as the paper compares against it): the same two VGG16 stacks,
// conv5_3 -> 2x2 max pool -> SAFA (8 heads, attention from the channel MAX) per branch, the two
// 4096-d descriptors concatenated -> FC 512 + ReLU -> FC 2: the camera's offset from the patch
// centre divided by half the patch size (x right, y down). Trained with MSE.
class CvrNetImpl : public torch::nn::Module {
 public:
  explicit CvrNetImpl(const ModelOptions& options);
  torch::Tensor forward(const torch::Tensor& ground, const torch::Tensor& satellite);  // [B, 2]
  void initialise();
  void setChannelsLast(bool on);  // as CrossViewNet's
  Vgg16 vgg_ground{nullptr}, vgg_sat{nullptr};
  Safa safa_ground{nullptr}, safa_sat{nullptr};
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};

 private:
  ModelOptions o_;
  bool channels_last_ = false;
};
TORCH_MODULE(CvrNet);

// The decoder's upsampling: `up`'s 3x3 stride-2 transposed convolution (padding 1, output
// padding 1) of x [B, Ci, h, w] -> [B, Co, 2h, 2w], computed exactly (same parameters, same
// function up to float rounding) as a 2x2 convolution to 4 * Co channels followed by a pixel
// shuffle. Output row 2m + a takes input rows m .. m + 1: for a = 0 only row m, through kernel
// row 1; for a = 1 row m through kernel row 2 and row m + 1 through kernel row 0 (columns alike),
// so the 2x2 kernel of output phase (a, b) holds those taps and zeros elsewhere, over the input
// padded by one zero row and column at the bottom and right. Why: LibTorch 1.13's CPU transposed
// convolution has no NHWC fast path (Debian's python3-torch 1.13, same kernels, 16 -> 16 channels,
// 64^2 -> 128^2 px, batch 8, fwd + bwd: 48 ms NHWC, 31 ms NCHW; this form 9 ms NHWC): this form
// runs on oneDNN's NHWC convolution like the rest of the network (channels-last note below).
// constant (optional, [B, Cg]): Cg more input channels after x's, each the same value at every
// position (the ground descriptor in S+G / S+M+G): the result equals upsample2x of x and constant
// concatenated (up to float rounding; up's Ci = Cx + Cg), but their share is computed on a 2 x 2
// map, not on H x W (at bench/learn's N = 16, 512 of the first stage's 1025 input channels: half its
// multiply-adds, about a quarter of the decoder's; yet only ~3 % of a bfloat16 training step's time
// and ~5 % of a float32 one's, README).
torch::Tensor upsample2x(const torch::nn::ConvTranspose2d& up, const torch::Tensor& x,
                         const torch::Tensor& constant = torch::Tensor());

// Row b of x (dim 0) repeated counts[b] times, in order (the satellite side's features for each
// patch's ground images, CrossViewNet::forward with rows_per_patch). Keeps x's memory format (a
// channels-last 4-D x gives a channels-last result) and builds each run of equal counts as one
// broadcast copy, so the backward is a sum over the copies. Tensor::repeat_interleave(counts)
// would be an index_select: its result is NCHW whatever x's format (one more transposing copy
// before the channels-last decoder) and its backward an index_add_. counts.size() == x.size(0),
// each count >= 1.
torch::Tensor repeatRows(const torch::Tensor& x, const std::vector<std::int64_t>& counts);

// Channels-last on CPU: LibTorch 1.13 runs NHWC convolutions on oneDNN directly, NCHW ones
// through slower kernels. cvml-bench-train at bench/learn's configuration (L 128, N 4, width 1/8,
// batch 8, 2 threads) measured a training step of 0.135 s NCHW with ConvTranspose2d, 0.136 s NCHW
// with upsample2x and 0.097 s NHWC with upsample2x (2026-12-17). cvml-train, cvml-eval and
// cvml-bench-train use NHWC on CPU; on CUDA the models stay NCHW (cuDNN's fp32 default; not
// measured here). Saved state dicts are NCHW-contiguous either way (saveStateDict).

std::int64_t parameterCount(const torch::nn::Module& m);

// Mixed precision (train.precision, config.hpp): while a Bf16Autocast made with on = true lives,
// forward passes on `device` run under PyTorch's autocast to bfloat16: convolutions and matrix
// products in bfloat16 (their float32 weights cast once per pass), the parameters, their
// gradients and the optimiser's state float32 as ever; the backward pass follows the casts it
// recorded, so it needs no guard. Inside it both networks switch autocast off again
// where precision decides the output: their descriptors (SAFA, L2 normalisation), CrossViewNet's
// matching scores and 1-channel output conv (the logits of an L x L softmax), CVR's two fully
// connected layers; their outputs are float32 either way. on = false changes nothing. Not
// reentrant across threads (autocast state is per thread: make it on the thread that runs the
// pass). On its destruction the cast weights are dropped (autocast's cache), so the next pass casts
// the weights the optimiser has just updated.
class Bf16Autocast {
 public:
  Bf16Autocast(bool on, const torch::Device& device);
  ~Bf16Autocast();
  Bf16Autocast(const Bf16Autocast&) = delete;
  Bf16Autocast& operator=(const Bf16Autocast&) = delete;

 private:
  bool on_, cuda_, was_enabled_ = false;
  at::ScalarType was_dtype_ = at::kFloat;
};

}  // namespace cvml::train

namespace cvml::train {

// Process-wide CPU settings for training and benchmarking, called by cvml-train's and
// cvml-bench-train's main (a library should not change them behind a caller's back):
// - glibc malloc keeps freed memory (M_MMAP_THRESHOLD 32 MiB, its maximum; M_TRIM_THRESHOLD and
//   M_TOP_PAD large): otherwise every step's activations are mmap'ed, page-faulted and zeroed
//   anew and the heap is trimmed after each step (bench/train measured 1.7-1.9x faster steps at
//   L = 128 on this project's VM);
// - OpenBLAS's own thread pool is set to one thread when present: LibTorch already runs its
//   threads through OpenMP, and OpenBLAS's spinning pool competes with them for the same cores.
// Returns a one-line description of what was set.
std::string tuneCpuRuntime();

}  // namespace cvml::train
