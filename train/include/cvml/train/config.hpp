#pragma once
// cvml-train's run configuration: a TOML file (toml++) plus `--set section.key=value` overrides.
// Every key has a default; an unknown key is an error naming it and the file. Relative paths are
// taken from the current directory and written back absolute in the run folder's config.toml.
//
//   [data]                                   [model]
//   dataset = "vigor"      # vigor|robotcar  arch = "cvml"           # cvml (the paper's) | cvr
//   root = "VIGOR"         # VIGOR / Oxford  satellite_size = 512    # L, px
//   train = "splits/same_area/train.txt"     cells = 8               # N
//                                            satellite_stride = 16   # 16 | 8 | 4 (ModelOptions)
//   val = "splits/same_area/val.txt"         fusion = "S+M"          # S+M | M | S+G | S+M+G
//          # robotcar: split names            width = 1.0             # width multiplier
//   city = ""              # vigor, see loader  decoder_floor = 16
//   map = ""               # robotcar mosaic    heads = 8   ground_pool = true  # see ModelOptions
//                                            ground_every_stage = false   # see ModelOptions
//                                            matching_every_stage = false # see ModelOptions
//   semi_positives = false                   keep_prob = 0.8   decoder_norm = "none" # | batch
//                                            matching_gain = 1.0   encoder_norm = "none" # | batch
//   orientation_noise_deg = 0.0              weights = ""            # torchvision vgg16 .pth
//                                            output_subpixels = 1    # heat-map cells per px: 1|2|4
//   augment = "none"       # vigor training: none | mirror | dihedral (loader::VigorAugment)
//   satellite_cache_mb = 0 # vigor: decoded satellite images kept per worker process (MiB)
//   ground_width = 640     ground_height = 320
//   storage = "float32"    normalization = "imagenet"    workers = 2    prefetch = 2
//   edge = "error"         # robotcar: a patch that leaves the mosaic is an error | "pad" (black)
//   labels = "corrected"   # vigor: corrected labels' per-city m/px | "original" (VIGOR's 0.114)
//   [train]
//   epochs = 10   batch_size = 8   lr = 1e-5   beta = 1e4   temperature = 0.1   seed = 42
//   target_sigma_px = 0 (the heat-map target's Gaussian sigma in satellite pixels; 0 = the paper's
//   4 px at L = 512, scaled to L: loader::defaultTargetSigma)   target_sigma_final_px = 0 (0 = that
//   sigma throughout; > 0, cosine schedule only: the sigma follows the rate's cosine down to this,
//   see scheduledTargetSigmaAt)   beta_final = 0 (0 = beta throughout; > 0, cosine schedule only:
//   beta follows the rate's cosine geometrically down to this, see scheduledBetaAt)
//   orientation_negatives = 0 (VIGOR: turned copies of each panorama as negatives, see Optim)
//   orientation_right_angle_share = 0.2 (how often those turns are 90, 180 or 270 deg, see Optim)
//   orientation_negatives_fraction = 1 (the share of each batch's samples that get them, see Optim)
//   steps_per_epoch = 0 (0 = the whole split)   val_batches = 0 (0 = all)   val_every = 1 (validate
//   after every val_every-th epoch and after the run's last, see Optim)   early_stop = 0 (validations
//   without improvement of the validation mean error; 0 = off)   checkpoint_every = 0 (steps; 0 =
//   at each epoch's end only)   threads = 0 (0 = all cores)   device = "cpu" (cpu | cuda)
//   time_limit_s = 0 (wall seconds since this session's first step, validation included; 0 =
//   none: when reached, the epoch ends
//   early -- validation, weights, a checkpoint at the next epoch -- and training stops; what the
//   learning benchmark uses to give the network and CVR the same budget)
//   lr_schedule = "constant" (| "cosine": from lr down to lr * lr_final over schedule_steps steps,
//   then held; see scheduledLr)   lr_final = 0.01   schedule_steps = 0 (0 = epochs x steps per
//   epoch: set it where train.time_limit_s ends the run first)   lr_decay_start = 0 (cosine: the
//   share of the horizon at the constant lr before the decay begins; 0.8 = a cosine over the last
//   fifth)   schedule_clock = "steps" (| "time": the horizon is train.time_limit_s, progress the
//   session's seconds; for runs that a time limit ends, whose step count is not known beforehand)
//   precision = "fp32" (| "bf16": mixed precision, the training forward passes under bfloat16
//   autocast | "auto": bf16 where the CPU has bfloat16 instructions, fp32 otherwise; see Optim)
//   ema_decay = 0 (0 = off; in (0, 1): validation and the saved weights are an exponential moving
//   average of the weights, weight_average.hpp)

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace cvml::train {

struct TrainConfig {
  struct Data {
    std::string dataset = "vigor";
    std::string root, train, val, city, map;
    bool semi_positives = false;
    double orientation_noise_deg = 0;
    std::string augment = "none";   // vigor training: loader::kVigorAugmentNames (none | mirror | dihedral)
    double satellite_cache_mb = 0;  // vigor: decoded satellite images kept per worker (MiB; 0 = none)
    int ground_width = 640, ground_height = 320;
    std::string storage = "float32", normalization = "imagenet";
    std::string edge = "error";        // robotcar: a patch leaving the map is an error, or padded (black)
    std::string labels = "corrected";  // vigor: data::kVigorLabelsNames (metres per pixel of the labels)
    int workers = 2, prefetch = 2;
  } data;
  struct Model {
    std::string arch = "cvml";
    int satellite_size = 512, cells = 8;
    int satellite_stride = 16;  // ModelOptions::satellite_stride (16 = the paper's VGG16)
    std::string fusion = "S+M";
    double width = 1.0;
    int decoder_floor = 16, heads = 8;
    bool ground_pool = true;
    bool ground_every_stage = false;    // ModelOptions::ground_every_stage (false = the paper's)
    bool matching_every_stage = false;  // ModelOptions::matching_every_stage (false = the paper's)
    std::string decoder_norm = "none";  // none (the paper's) | batch (ModelOptions::decoder_norm)
    std::string encoder_norm = "none";  // none (the paper's) | batch (ModelOptions::encoder_norm)
    double matching_gain = 1;           // ModelOptions::matching_gain (1 = the paper's)
    int output_subpixels = 1;           // ModelOptions::output_subpixels: heat-map cells per px (1 = the paper's)
    double keep_prob = 0.8;
    std::string weights;
  } model;
  struct Optim {
    int epochs = 10, batch_size = 8;
    double lr = 1e-5, beta = 1e4, temperature = 0.1;
    // 0, or L_sim's weight at the schedule's horizon (lr_schedule = "cosine" only): beta while the
    // rate is constant, then geometrically with the rate's cosine down to this one
    // (scheduledBetaAt), so that while the rate decays more of the encoders' gradient comes from
    // the heat map (under Adam beta sets the two losses' shares of it, not the step's size). CVR,
    // which has no L_sim, ignores it.
    double beta_final = 0;
    // The sigma of the Gaussian around the camera that L_out's target is (losses.hpp), in satellite
    // pixels (at model.output_subpixels k the target is made on the k L x k L map, k sigma cells
    // wide); 0 = the paper's 4 px at L = 512 scaled to L (4 L / 512: 1 px at L = 128). It also sets
    // L_sim's positive cells (those within 3.03 sigma of the camera). The optimum of L_out is the
    // target itself, so sigma bounds how much probability a perfect network puts on the camera's
    // cell (about 1 / (2 pi (k sigma)^2) for k sigma >= 1 cell).
    double target_sigma_px = 0;
    // 0, or the target's sigma at the schedule's horizon (px, 0.1 .. L; lr_schedule = "cosine"
    // only): coarse to fine, the sigma above while the rate is constant, then the rate's cosine
    // from it down to this one (scheduledTargetSigmaAt), on the schedule's clock. The trainer then
    // makes each step's target from the batch's cameras (heatmapTargets in torch_batch.hpp) instead of
    // taking the loader's; L_sim's positive cells narrow with it. Validation and cvml-eval are
    // unaffected (their metrics take no target); CVR, which regresses the offset, ignores it.
    double target_sigma_final_px = 0;
    // VIGOR, the paper's network: K copies of each training panorama turned by distinct random
    // multiples of 22.5 deg, scored against the same patch, one softmax over all 1 + K maps with
    // the target on the aligned one (losses.hpp); 0 = the paper's training. CVR ignores it.
    int orientation_negatives = 0;
    // The probability that a negative is turned by 90, 180 or 270 deg (at K = 1; for K > 1 the
    // turns' weights, see orientationNegatives in losses.hpp). 0.2 = 3 / 15: all 15 turns alike.
    double orientation_right_angle_share = 0.2;
    // The share of each batch's samples that get the K negatives: the first round(f B) of the B
    // (at least 1; the loader's order is a random permutation, so a random subset); the others are
    // trained as in the paper. 1 = every sample. A negative costs a ground-encoder and a decoder
    // pass; f < 1 buys steps with them (orientationNegatives, heatmapLoss's partly turned form).
    double orientation_negatives_fraction = 1;
    std::uint64_t seed = 42;
    int steps_per_epoch = 0, val_batches = 0, early_stop = 0, checkpoint_every = 0, threads = 0;
    // Validation after epochs val_every - 1, 2 val_every - 1, ... (0-based) and always after the
    // run's last epoch (the epochs count or the time limit reached), so the last and the best
    // weights are always validated ones; the epochs between write NaN validation figures and are
    // not candidates for best_weights.pt. 1 = every epoch. Validation is part of the time limit's
    // clock: a time-limited run with fewer validations trains more steps in the same budget.
    int val_every = 1;
    double time_limit_s = 0;
    std::string device = "cpu";
    std::string lr_schedule = "constant";  // constant | cosine (scheduledLr)
    double lr_final = 0.01;                // cosine: the rate at the horizon, as a fraction of lr
    std::int64_t schedule_steps = 0;       // cosine: the horizon in steps (0 = epochs x steps per epoch)
    double lr_decay_start = 0;             // cosine: the horizon's share held at lr first, in [0, 1)
    // What the horizon is measured in: "steps" (schedule_steps; a function of the step, so a
    // resumed run follows the same rates) or "time" (train.time_limit_s; progress = wall seconds
    // since this session's first step, validation included, the time limit's own clock: a resumed
    // run starts its clock, and its schedule, afresh, as it does its time limit).
    std::string schedule_clock = "steps";
    // The arithmetic of training's forward passes (both models): "fp32", or "bf16" (mixed
    // precision: PyTorch's autocast to bfloat16 around each training forward pass, so the
    // convolutions and matrix products run in bfloat16 while the weights, their gradients, Adam's
    // state, the losses and CrossViewNet's descriptors, matching scores and output conv stay float32;
    // see Bf16Autocast in model.hpp), or "auto": bf16 on a CPU with bfloat16 instructions
    // (AVX512-BF16 or AMX-BF16: cpuHasNativeBf16), fp32 otherwise and on CUDA (where "bf16" is for the
    // user to choose on GPUs that have it). Validation and cvml-eval run in float32 either way.
    std::string precision = "fp32";
    // 0, or the decay d of an exponential moving average of the weights (WeightAverage: d_n =
    // min(d, (1 + n) / (10 + n)) at step n; ~1 / (1 - d) steps averaged): validation, the best
    // epoch's choice, val_temperature, best_weights.pt and last_weights.pt use the average, the
    // optimiser steps the raw weights (checkpoint.pt holds both).
    double ema_decay = 0;
  } train;

  // Reads `path` (empty: defaults only), applies the overrides ("section.key=value", the value in
  // TOML syntax or a bare string), checks every value. Throws cvml::Error("train", ...).
  static TrainConfig load(const std::filesystem::path& path, const std::vector<std::string>& overrides);
  // The resolved configuration as TOML (what the run folder's config.toml holds).
  std::string toToml() const;
  void check() const;
};

// Whether this CPU executes bfloat16 arithmetic natively: AVX512-BF16 (CPUID leaf 7 sub-leaf 1,
// EAX bit 5) or AMX-BF16 (leaf 7 sub-leaf 0, EDX bit 22), the instructions oneDNN's bfloat16
// convolutions use; false on other architectures. Without them PyTorch emulates bfloat16 and a
// mixed-precision step is slower, not faster.
bool cpuHasNativeBf16();
// Whether train.precision means bfloat16 autocast on `device` ("bf16"; "auto" on a CPU with
// native bfloat16 instructions).
bool trainsInBf16(const TrainConfig::Optim& train, const std::string& device);

// The learning rate at `progress` through the schedule's horizon (0 = the first step, 1 = the
// horizon; clamped to [0, 1]): train.lr throughout for "constant"; for "cosine", with
// d = train.lr_decay_start, f = train.lr_final and u = max(0, progress - d) / (1 - d),
// lr * (f + (1 - f) * (1 + cos(pi * u)) / 2): lr up to d, lr * (1 + f) / 2 half way from d to the
// horizon, lr * f from the horizon on.
double scheduledLrAt(const TrainConfig::Optim& train, double progress);
// The steps clock's progress of optimiser step `step` (0-based) towards a horizon of `horizon`
// steps: clamp(step, 0, horizon) / horizon. horizon >= 1 (else cvml::Error).
double scheduleProgress(std::int64_t step, std::int64_t horizon);
// The rate of optimiser step `step` (0-based: the number of steps already taken) for a run whose
// horizon is `horizon` steps: scheduledLrAt(train, scheduleProgress(step, horizon)). A function of
// the step only, so a resumed run follows the same rates. horizon >= 1.
double scheduledLr(const TrainConfig::Optim& train, std::int64_t step, std::int64_t horizon);
// The heat-map target's sigma at `progress` (as scheduledLrAt's) for a run whose constant sigma is
// `sigma0` (train.target_sigma_px resolved: 0 means the paper's, the caller passes its value):
// sigma0 throughout when train.target_sigma_final_px is 0; otherwise, with u as in scheduledLrAt,
// s1 + (sigma0 - s1) (1 + cos(pi u)) / 2 for s1 = target_sigma_final_px: sigma0 up to
// lr_decay_start, their mean half way from there to the horizon, s1 from the horizon on.
double scheduledTargetSigmaAt(const TrainConfig::Optim& train, double progress, double sigma0);
// L_sim's weight at `progress` (as scheduledLrAt's): train.beta throughout when train.beta_final is
// 0; otherwise, with c = (1 + cos(pi u)) / 2 and u as in scheduledLrAt, beta^c beta_final^(1 - c)
// (geometric: halfway through the decay the geometric mean, e.g. 1e3 between 1e4 and 1e2).
double scheduledBetaAt(const TrainConfig::Optim& train, double progress);

// How many of a batch of `batch` samples get the orientation negatives at
// train.orientation_negatives_fraction = `fraction`: round(fraction * batch), at least 1 and at
// most batch (so fraction 1 is every sample). 0 < fraction <= 1, batch >= 1.
std::int64_t turnedSamples(double fraction, std::int64_t batch);

}  // namespace cvml::train
