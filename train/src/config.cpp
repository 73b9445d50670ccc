#include "cvml/train/config.hpp"

#include <toml++/toml.h>
#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>
#endif

#include <algorithm>
#include <cmath>
#include <set>
#include <sstream>

#include "cvml/common/enum_names.hpp"
#include "cvml/common/error.hpp"
#include "cvml/data/vigor.hpp"
#include "cvml/loader/datasets.hpp"

namespace fs = std::filesystem;

namespace cvml::train {

namespace {

// Reads known keys out of the table, type-checked, and remembers which keys it knew.
class Binder {
 public:
  Binder(const toml::table& t, std::string source) : t_(t), source_(std::move(source)) {}

  template <typename T>
  void bind(const std::string& section, const std::string& key, T& out) {
    known_.insert(section + "." + key);
    const toml::node* node = t_.at_path(section + "." + key).node();
    if (!node) return;
    if constexpr (std::is_same_v<T, bool>) {
      if (auto v = node->value_exact<bool>()) return void(out = *v);
    } else if constexpr (std::is_same_v<T, std::string>) {
      if (auto v = node->value_exact<std::string>()) return void(out = *v);
    } else if constexpr (std::is_floating_point_v<T>) {
      if (auto v = node->value<double>(); v && (node->is_floating_point() || node->is_integer())) return void(out = *v);
    } else {
      if (auto v = node->value_exact<std::int64_t>()) {
        if (*v < 0 && std::is_unsigned_v<T>) fail(section + "." + key, "must not be negative");
        return void(out = static_cast<T>(*v));
      }
    }
    fail(section + "." + key, std::string("must be ") + (std::is_same_v<T, bool>          ? "true or false"
                                                         : std::is_same_v<T, std::string> ? "a string"
                                                         : std::is_floating_point_v<T>    ? "a number"
                                                                                          : "an integer"));
  }

  // Every key of the table must have been bound.
  void rejectUnknown() const {
    for (auto&& [section, node] : t_) {
      const std::string s(section.str());
      if (!node.is_table()) fail(s, "is not a section ([data], [model] or [train])");
      for (auto&& [key, value] : *node.as_table()) {
        (void)value;
        const std::string full = s + "." + std::string(key.str());
        if (!known_.count(full)) fail(full, "is not a known key");
      }
    }
  }

  [[noreturn]] void fail(const std::string& key, const std::string& why) const {
    throw Error("train", source_ + ": " + key + " " + why);
  }

 private:
  const toml::table& t_;
  std::string source_;
  std::set<std::string> known_;
};

void applyOverride(toml::table& t, const std::string& kv) {
  const auto eq = kv.find('=');
  const auto dot = kv.find('.');
  if (eq == std::string::npos || dot == std::string::npos || dot > eq)
    throw Error("train", "--set " + kv + ": expected section.key=value");
  const std::string section = kv.substr(0, dot), key = kv.substr(dot + 1, eq - dot - 1), text = kv.substr(eq + 1);
  if (section.empty() || key.empty()) throw Error("train", "--set " + kv + ": expected section.key=value");
  if (!t.contains(section)) t.insert(section, toml::table{});
  toml::table* sec = t[section].as_table();
  if (!sec) throw Error("train", "--set " + kv + ": " + section + " is not a section");
  // The value in TOML syntax (numbers, true/false, "quoted"), else a bare string.
  try {
    toml::table parsed = toml::parse("v = " + text);
    sec->insert_or_assign(key, std::move(*parsed.get("v")));
  } catch (const toml::parse_error&) {
    sec->insert_or_assign(key, text);
  }
}

std::string absolute(const std::string& p) {
  return p.empty() ? p : fs::absolute(p).lexically_normal().string();
}

}  // namespace

TrainConfig TrainConfig::load(const fs::path& path, const std::vector<std::string>& overrides) {
  toml::table t;
  if (!path.empty()) {
    if (!fs::is_regular_file(path)) throw Error("train", path.string() + ": config file not found");
    try {
      t = toml::parse_file(path.string());
    } catch (const toml::parse_error& e) {
      throw Error("train",
                  path.string() + ":" + std::to_string(e.source().begin.line) + ": " + std::string(e.description()));
    }
  }
  for (const auto& kv : overrides) applyOverride(t, kv);
  TrainConfig c;
  Binder b(t, path.empty() ? std::string("configuration") : path.string());
  b.bind("data", "dataset", c.data.dataset);
  b.bind("data", "root", c.data.root);
  b.bind("data", "train", c.data.train);
  b.bind("data", "val", c.data.val);
  b.bind("data", "city", c.data.city);
  b.bind("data", "map", c.data.map);
  b.bind("data", "semi_positives", c.data.semi_positives);
  b.bind("data", "orientation_noise_deg", c.data.orientation_noise_deg);
  b.bind("data", "augment", c.data.augment);
  b.bind("data", "satellite_cache_mb", c.data.satellite_cache_mb);
  b.bind("data", "ground_width", c.data.ground_width);
  b.bind("data", "ground_height", c.data.ground_height);
  b.bind("data", "storage", c.data.storage);
  b.bind("data", "normalization", c.data.normalization);
  b.bind("data", "edge", c.data.edge);
  b.bind("data", "labels", c.data.labels);
  b.bind("data", "workers", c.data.workers);
  b.bind("data", "prefetch", c.data.prefetch);
  b.bind("model", "arch", c.model.arch);
  b.bind("model", "satellite_size", c.model.satellite_size);
  b.bind("model", "cells", c.model.cells);
  b.bind("model", "satellite_stride", c.model.satellite_stride);
  b.bind("model", "fusion", c.model.fusion);
  b.bind("model", "width", c.model.width);
  b.bind("model", "decoder_floor", c.model.decoder_floor);
  b.bind("model", "heads", c.model.heads);
  b.bind("model", "ground_pool", c.model.ground_pool);
  b.bind("model", "ground_every_stage", c.model.ground_every_stage);
  b.bind("model", "matching_every_stage", c.model.matching_every_stage);
  b.bind("model", "decoder_norm", c.model.decoder_norm);
  b.bind("model", "encoder_norm", c.model.encoder_norm);
  b.bind("model", "matching_gain", c.model.matching_gain);
  b.bind("model", "output_subpixels", c.model.output_subpixels);
  b.bind("model", "keep_prob", c.model.keep_prob);
  b.bind("model", "weights", c.model.weights);
  b.bind("train", "epochs", c.train.epochs);
  b.bind("train", "batch_size", c.train.batch_size);
  b.bind("train", "lr", c.train.lr);
  b.bind("train", "beta", c.train.beta);
  b.bind("train", "beta_final", c.train.beta_final);
  b.bind("train", "temperature", c.train.temperature);
  b.bind("train", "target_sigma_px", c.train.target_sigma_px);
  b.bind("train", "target_sigma_final_px", c.train.target_sigma_final_px);
  b.bind("train", "orientation_negatives", c.train.orientation_negatives);
  b.bind("train", "orientation_right_angle_share", c.train.orientation_right_angle_share);
  b.bind("train", "orientation_negatives_fraction", c.train.orientation_negatives_fraction);
  b.bind("train", "seed", c.train.seed);
  b.bind("train", "steps_per_epoch", c.train.steps_per_epoch);
  b.bind("train", "val_batches", c.train.val_batches);
  b.bind("train", "val_every", c.train.val_every);
  b.bind("train", "early_stop", c.train.early_stop);
  b.bind("train", "checkpoint_every", c.train.checkpoint_every);
  b.bind("train", "time_limit_s", c.train.time_limit_s);
  b.bind("train", "threads", c.train.threads);
  b.bind("train", "device", c.train.device);
  b.bind("train", "lr_schedule", c.train.lr_schedule);
  b.bind("train", "lr_final", c.train.lr_final);
  b.bind("train", "schedule_steps", c.train.schedule_steps);
  b.bind("train", "lr_decay_start", c.train.lr_decay_start);
  b.bind("train", "schedule_clock", c.train.schedule_clock);
  b.bind("train", "precision", c.train.precision);
  b.bind("train", "ema_decay", c.train.ema_decay);
  b.rejectUnknown();
  c.data.root = absolute(c.data.root);
  c.data.map = absolute(c.data.map);
  c.model.weights = absolute(c.model.weights);
  if (c.data.dataset == "vigor") {
    c.data.train = absolute(c.data.train);
    c.data.val = absolute(c.data.val);
  }
  c.check();
  return c;
}

void TrainConfig::check() const {
  const auto bad = [](const std::string& what) { throw Error("train", what); };
  if (data.dataset != "vigor" && data.dataset != "robotcar") bad("data.dataset must be vigor or robotcar");
  if (data.root.empty()) bad("data.root is required (the VIGOR or Oxford_split folder)");
  if (data.train.empty()) bad("data.train is required");
  if (data.dataset == "robotcar" && data.map.empty()) bad("data.map is required for robotcar (the satellite mosaic)");
  if (data.dataset == "vigor") {
    for (const std::string* p : {&data.train, &data.val})
      if (!p->empty() && !fs::is_regular_file(*p)) bad("split file " + *p + " not found");
  }
  if (!data.root.empty() && !fs::is_directory(data.root)) bad("data.root " + data.root + " is not a folder");
  if (!model.weights.empty() && !fs::is_regular_file(model.weights))
    bad("model.weights " + model.weights + " not found");
  if (data.workers < 0 || data.workers > 64) bad("data.workers must be within 0 .. 64");
  if (!(data.satellite_cache_mb >= 0 && data.satellite_cache_mb <= 1 << 20))
    bad("data.satellite_cache_mb must be within 0 .. 1048576");
  if (data.edge != "error" && data.edge != "pad") bad("data.edge must be error or pad");
  if (!tryParseEnum(data::kVigorLabelsNames, data.labels))
    bad("data.labels must be " + enumChoices(data::kVigorLabelsNames));
  const auto augment = tryParseEnum(loader::kVigorAugmentNames, data.augment);
  if (!augment) bad("data.augment must be " + enumChoices(loader::kVigorAugmentNames));
  if (*augment != loader::VigorAugment::kNone && data.dataset != "vigor")
    bad("data.augment is for VIGOR (RobotCar's patch is turned to the heading): it must be none here");
  if (model.arch != "cvml" && model.arch != "cvr") bad("model.arch must be cvml or cvr");
  if (model.decoder_norm != "none" && model.decoder_norm != "batch")
    bad("model.decoder_norm must be none or batch (CVR, which has no decoder, ignores it)");
  if (model.encoder_norm != "none" && model.encoder_norm != "batch") bad("model.encoder_norm must be none or batch");
  if (model.encoder_norm != "none" && !model.weights.empty())
    bad("model.weights are torchvision's vgg16, without batch norms: they need model.encoder_norm = none");
  if (!(model.matching_gain > 0 && model.matching_gain <= 1000)) bad("model.matching_gain must be within (0, 1000]");
  if (model.output_subpixels != 1 && model.output_subpixels != 2 && model.output_subpixels != 4)
    bad("model.output_subpixels must be 1, 2 or 4 (heat-map cells per satellite pixel and axis)");
  if (model.fusion == "S+G" && model.matching_gain != Model{}.matching_gain)
    bad("model.matching_gain scales the matching scores in the decoder: fusion S+G has none");
  if (model.ground_every_stage && model.fusion != "S+G" && model.fusion != "S+M+G")
    bad("model.ground_every_stage needs a fusion with the ground descriptor (S+G or S+M+G)");
  if (train.epochs < 1) bad("train.epochs must be >= 1");
  if (train.batch_size < 1) bad("train.batch_size must be >= 1");
  if (!(train.lr > 0)) bad("train.lr must be > 0");
  if (!(train.beta >= 0)) bad("train.beta must be >= 0");
  if (!(train.beta_final >= 0 && std::isfinite(train.beta_final))) bad("train.beta_final must be >= 0");
  if (train.beta_final != 0 && train.lr_schedule != "cosine")
    bad("train.beta_final lowers beta with the rate's cosine: it needs train.lr_schedule = \"cosine\"");
  if (train.beta_final != 0 && !(train.beta > 0))
    bad("train.beta_final needs train.beta > 0 (the schedule is geometric)");
  if (!(train.temperature > 0)) bad("train.temperature must be > 0");
  if (!(train.target_sigma_px == 0 || (train.target_sigma_px >= 0.1 && train.target_sigma_px <= model.satellite_size)))
    bad("train.target_sigma_px must be 0 (the paper's 4 px at L = 512, scaled) or within 0.1 .. model.satellite_size "
        "px");
  if (!(train.target_sigma_final_px == 0 ||
        (train.target_sigma_final_px >= 0.1 && train.target_sigma_final_px <= model.satellite_size)))
    bad("train.target_sigma_final_px must be 0 (sigma constant) or within 0.1 .. model.satellite_size px");
  if (train.target_sigma_final_px != 0 && train.lr_schedule != "cosine")
    bad("train.target_sigma_final_px narrows the target with the rate's cosine: it needs train.lr_schedule = "
        "\"cosine\"");
  if (train.orientation_negatives < 0 || train.orientation_negatives > 15)
    bad("train.orientation_negatives must be within 0 .. 15");
  if (train.orientation_negatives > 0 && data.dataset != "vigor")
    bad("train.orientation_negatives turns panoramas: it is for VIGOR (RobotCar's camera is not one), keep it 0");
  if (train.orientation_negatives > 0 && data.ground_width % 16 != 0)
    bad("train.orientation_negatives needs data.ground_width to be a multiple of 16 (22.5 deg in whole columns)");
  if (!(train.orientation_right_angle_share >= 0 && train.orientation_right_angle_share <= 1))
    bad("train.orientation_right_angle_share must be within 0 .. 1");
  if (train.orientation_negatives == 0 && train.orientation_right_angle_share != Optim{}.orientation_right_angle_share)
    bad("train.orientation_right_angle_share weighs the orientation negatives' turns: it needs "
        "train.orientation_negatives > 0");
  if (!(train.orientation_negatives_fraction > 0 && train.orientation_negatives_fraction <= 1))
    bad("train.orientation_negatives_fraction must be within (0, 1]");
  if (train.orientation_negatives == 0 &&
      train.orientation_negatives_fraction != Optim{}.orientation_negatives_fraction)
    bad("train.orientation_negatives_fraction is the share of each batch that gets the orientation negatives: it "
        "needs train.orientation_negatives > 0");
  if (train.steps_per_epoch < 0 || train.val_batches < 0 || train.early_stop < 0 || train.checkpoint_every < 0 ||
      train.threads < 0)
    bad("train.steps_per_epoch, val_batches, early_stop, checkpoint_every and threads must be >= 0");
  if (train.val_every < 1) bad("train.val_every must be >= 1 (1 = validate after every epoch)");
  if (train.device != "cpu" && train.device != "cuda") bad("train.device must be cpu or cuda");
  if (!(train.time_limit_s >= 0) || !std::isfinite(train.time_limit_s)) bad("train.time_limit_s must be >= 0");
  if (train.lr_schedule != "constant" && train.lr_schedule != "cosine")
    bad("train.lr_schedule must be constant or cosine");
  if (!(train.lr_final > 0 && train.lr_final <= 1)) bad("train.lr_final must be in (0, 1] (a fraction of train.lr)");
  if (train.schedule_steps < 0) bad("train.schedule_steps must be >= 0 (0 = epochs x steps per epoch)");
  if (!(train.lr_decay_start >= 0 && train.lr_decay_start < 1))
    bad("train.lr_decay_start must be in [0, 1) (the share of the horizon before the decay)");
  if (train.schedule_clock != "steps" && train.schedule_clock != "time")
    bad("train.schedule_clock must be steps or time");
  if (train.schedule_clock == "time" && !(train.time_limit_s > 0))
    bad("train.schedule_clock = \"time\" measures the schedule against train.time_limit_s: set it > 0");
  // Keys that would be silently ignored (as orientation_right_angle_share is refused without
  // negatives): the cosine's shape without the cosine, a step horizon on the time clock.
  if (train.lr_schedule == "constant" &&
      (train.lr_decay_start != 0 || train.schedule_steps != 0 || train.schedule_clock != "steps"))
    bad("train.lr_decay_start, schedule_steps and schedule_clock shape the cosine schedule: they need "
        "train.lr_schedule = \"cosine\"");
  if (train.schedule_clock == "time" && train.schedule_steps != 0)
    bad("train.schedule_steps is the horizon of the steps clock: with schedule_clock = \"time\" the horizon is "
        "train.time_limit_s");
  if (train.precision != "fp32" && train.precision != "bf16" && train.precision != "auto")
    bad("train.precision must be fp32, bf16 or auto");
  if (!(train.ema_decay == 0 || (train.ema_decay > 0 && train.ema_decay < 1)))
    bad("train.ema_decay must be 0 (off) or in (0, 1) (the weight average's decay per step)");
}

bool cpuHasNativeBf16() {
#if defined(__x86_64__) || defined(__i386__)
  unsigned a = 0, b = 0, c = 0, d = 0;
  if (!__get_cpuid_count(7, 0, &a, &b, &c, &d)) return false;
  const bool amx_bf16 = (d >> 22) & 1U;
  const unsigned max_subleaf = a;
  bool avx512_bf16 = false;
  if (max_subleaf >= 1 && __get_cpuid_count(7, 1, &a, &b, &c, &d)) avx512_bf16 = (a >> 5) & 1U;
  return amx_bf16 || avx512_bf16;
#else
  return false;
#endif
}

bool trainsInBf16(const TrainConfig::Optim& train, const std::string& device) {
  return train.precision == "bf16" || (train.precision == "auto" && device == "cpu" && cpuHasNativeBf16());
}

std::int64_t turnedSamples(double fraction, std::int64_t batch) {
  if (!(fraction > 0 && fraction <= 1) || batch < 1)
    throw Error("train", "turnedSamples: the fraction must be within (0, 1] and the batch >= 1");
  return std::clamp<std::int64_t>(std::llround(fraction * static_cast<double>(batch)), 1, batch);
}

namespace {

// The cosine schedule's share left at `progress`: 1 up to lr_decay_start, then (1 + cos(pi u)) / 2
// with u = (progress - d) / (1 - d), 0 from the horizon on (scheduledLrAt, scheduledTargetSigmaAt).
double cosineShare(const TrainConfig::Optim& train, double progress, const char* what) {
  if (std::isnan(progress)) throw Error("train", std::string("the ") + what + " schedule's progress is NaN");
  const double t = std::clamp(progress, 0.0, 1.0), d = train.lr_decay_start;
  const double u = t <= d ? 0.0 : (t - d) / (1 - d);
  return 0.5 * (1 + std::cos(M_PI * u));
}

}  // namespace

double scheduledLrAt(const TrainConfig::Optim& train, double progress) {
  if (train.lr_schedule == "constant") return train.lr;
  const double f = train.lr_final;
  return train.lr * (f + (1 - f) * cosineShare(train, progress, "learning-rate"));
}

double scheduleProgress(std::int64_t step, std::int64_t horizon) {
  if (horizon < 1) throw Error("train", "the learning-rate schedule needs a horizon of at least one step");
  return static_cast<double>(std::clamp<std::int64_t>(step, 0, horizon)) / static_cast<double>(horizon);
}

double scheduledLr(const TrainConfig::Optim& train, std::int64_t step, std::int64_t horizon) {
  if (train.lr_schedule == "constant") return train.lr;
  return scheduledLrAt(train, scheduleProgress(step, horizon));
}

double scheduledTargetSigmaAt(const TrainConfig::Optim& train, double progress, double sigma0) {
  if (train.target_sigma_final_px == 0) return sigma0;
  if (train.lr_schedule != "cosine") throw Error("train", "the target's sigma schedule needs the cosine schedule");
  const double s1 = train.target_sigma_final_px;
  return s1 + (sigma0 - s1) * cosineShare(train, progress, "target sigma");
}

double scheduledBetaAt(const TrainConfig::Optim& train, double progress) {
  if (train.beta_final == 0) return train.beta;
  if (train.lr_schedule != "cosine") throw Error("train", "the beta schedule needs the cosine schedule");
  const double c = cosineShare(train, progress, "beta");
  return std::exp(c * std::log(train.beta) + (1 - c) * std::log(train.beta_final));
}

std::string TrainConfig::toToml() const {
  toml::table t{{"data", toml::table{{"dataset", data.dataset},
                                     {"root", data.root},
                                     {"train", data.train},
                                     {"val", data.val},
                                     {"city", data.city},
                                     {"map", data.map},
                                     {"semi_positives", data.semi_positives},
                                     {"orientation_noise_deg", data.orientation_noise_deg},
                                     {"augment", data.augment},
                                     {"satellite_cache_mb", data.satellite_cache_mb},
                                     {"ground_width", data.ground_width},
                                     {"ground_height", data.ground_height},
                                     {"storage", data.storage},
                                     {"normalization", data.normalization},
                                     {"edge", data.edge},
                                     {"labels", data.labels},
                                     {"workers", data.workers},
                                     {"prefetch", data.prefetch}}},
                {"model", toml::table{{"arch", model.arch},
                                      {"satellite_size", model.satellite_size},
                                      {"cells", model.cells},
                                      {"satellite_stride", model.satellite_stride},
                                      {"fusion", model.fusion},
                                      {"width", model.width},
                                      {"decoder_floor", model.decoder_floor},
                                      {"heads", model.heads},
                                      {"ground_pool", model.ground_pool},
                                      {"ground_every_stage", model.ground_every_stage},
                                      {"matching_every_stage", model.matching_every_stage},
                                      {"decoder_norm", model.decoder_norm},
                                      {"encoder_norm", model.encoder_norm},
                                      {"matching_gain", model.matching_gain},
                                      {"output_subpixels", model.output_subpixels},
                                      {"keep_prob", model.keep_prob},
                                      {"weights", model.weights}}},
                {"train", toml::table{{"epochs", train.epochs},
                                      {"batch_size", train.batch_size},
                                      {"lr", train.lr},
                                      {"beta", train.beta},
                                      {"beta_final", train.beta_final},
                                      {"temperature", train.temperature},
                                      {"target_sigma_px", train.target_sigma_px},
                                      {"target_sigma_final_px", train.target_sigma_final_px},
                                      {"orientation_negatives", train.orientation_negatives},
                                      {"orientation_right_angle_share", train.orientation_right_angle_share},
                                      {"orientation_negatives_fraction", train.orientation_negatives_fraction},
                                      {"seed", static_cast<std::int64_t>(train.seed)},
                                      {"steps_per_epoch", train.steps_per_epoch},
                                      {"val_batches", train.val_batches},
                                      {"val_every", train.val_every},
                                      {"early_stop", train.early_stop},
                                      {"checkpoint_every", train.checkpoint_every},
                                      {"time_limit_s", train.time_limit_s},
                                      {"threads", train.threads},
                                      {"device", train.device},
                                      {"lr_schedule", train.lr_schedule},
                                      {"lr_final", train.lr_final},
                                      {"schedule_steps", train.schedule_steps},
                                      {"lr_decay_start", train.lr_decay_start},
                                      {"schedule_clock", train.schedule_clock},
                                      {"precision", train.precision},
                                      {"ema_decay", train.ema_decay}}}};
  std::ostringstream out;
  out << t << "\n";
  return out.str();
}

}  // namespace cvml::train
