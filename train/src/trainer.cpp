#include "cvml/train/trainer.hpp"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/torch.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <fstream>
#include <limits>
#include <memory>
#include <optional>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/prng.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/text.hpp"
#include "cvml/loader/datasets.hpp"
#include "cvml/loader/loader.hpp"
#include "cvml/train/data.hpp"
#include "cvml/train/losses.hpp"
#include "cvml/train/metrics.hpp"
#include "cvml/train/model.hpp"
#include "cvml/train/torch_batch.hpp"
#include "cvml/train/weight_average.hpp"
#include "cvml/train/weights.hpp"

namespace fs = std::filesystem;

namespace cvml::train {

namespace {

std::atomic<int> g_stop_signal{0};
extern "C" void onStopSignal(int sig) {
  g_stop_signal.store(sig);
}

using Clock = std::chrono::steady_clock;
double since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

struct Checkpoint {
  std::int64_t epoch = 0, batch = 0, step = 0, best_epoch = -1, bad_epochs = 0;
  double best = std::numeric_limits<double>::infinity();
  double loss_sum = 0;  // this epoch's losses so far (its mean goes to metrics_epochs.csv)
  std::int64_t loss_n = 0;
};

at::Generator cpuGenerator() {
  return at::detail::getDefaultCPUGenerator();
}

// `average`: the run's weight average (train.ema_decay), or null.
void saveCheckpoint(const fs::path& path, torch::nn::Module& model, torch::optim::Optimizer& opt,
                    const WeightAverage* average, const Checkpoint& c) {
  torch::serialize::OutputArchive archive, m, o;
  model.save(m);
  opt.save(o);
  archive.write("model", m);
  archive.write("optim", o);
  if (average) {
    torch::serialize::OutputArchive a;
    average->save(a);
    archive.write("weight_average", a);
  }
  archive.write("meta", torch::tensor({c.epoch, c.batch, c.step, c.best_epoch, c.bad_epochs, c.loss_n}, torch::kLong));
  archive.write("best", torch::tensor({c.best, c.loss_sum}, torch::kDouble));
  {
    at::Generator g = cpuGenerator();
    std::lock_guard<std::mutex> lock(g.mutex());
    archive.write("rng", g.get_state());
  }
  AtomicOutput out(path, true, "train");
  archive.save_to(out.tempPath().string());
  out.commit();
}

Checkpoint loadCheckpoint(const fs::path& path, torch::nn::Module& model, torch::optim::Optimizer& opt,
                          WeightAverage* average) {
  torch::serialize::InputArchive archive, m, o;
  try {
    archive.load_from(path.string());
    archive.read("model", m);
    archive.read("optim", o);
  } catch (const std::exception& e) {
    std::string what = e.what();
    throw Error("train", path.string() + ": not a cvml-train checkpoint (" + what.substr(0, what.find('\n')) + ")");
  }
  try {
    model.load(m);
  } catch (const std::exception& e) {
    std::string what = e.what();
    throw Error("train", path.string() + ": the checkpoint's model differs from the configured one (" +
                             what.substr(0, what.find('\n')) + ")");
  }
  opt.load(o);
  if (average) {
    torch::serialize::InputArchive a;
    if (!archive.try_read("weight_average", a))
      throw Error("train", path.string() + ": the checkpoint has no weight average (train.ema_decay)");
    average->load(a, path.string());
  }
  torch::Tensor meta, best, rng;
  archive.read("meta", meta);
  archive.read("best", best);
  archive.read("rng", rng);
  {
    at::Generator g = cpuGenerator();
    std::lock_guard<std::mutex> lock(g.mutex());
    g.set_state(rng);
  }
  Checkpoint c;
  c.epoch = meta[0].item<std::int64_t>();
  c.batch = meta[1].item<std::int64_t>();
  c.step = meta[2].item<std::int64_t>();
  c.best_epoch = meta[3].item<std::int64_t>();
  c.bad_epochs = meta[4].item<std::int64_t>();
  c.loss_n = meta[5].item<std::int64_t>();
  c.best = best[0].item<double>();
  c.loss_sum = best[1].item<double>();
  return c;
}

// Resume: rewrites the CSV with `header` (today's columns) and the rows whose `key` column is <=
// limit (those the checkpoint has seen), each field's text as it was (these files hold numbers
// only, so their bytes are unchanged). A file written by an older cvml-train that lacks some of
// today's columns is brought up to them: its rows get "nan" there (metrics_epochs.csv's
// val_temperature, since 2026-12-20); a column today's cvml-train does not write is an error. A
// torn last line (no final '\n': the run was killed while appending it) goes too; any other
// malformed row is an error naming file:line (CsvTable's rules).
void truncateCsv(const fs::path& path, std::string_view key, std::int64_t limit, std::string_view header) {
  if (!fs::is_regular_file(path)) return;
  std::string text = readFile(path, "train");
  if (!text.empty() && text.back() != '\n') {
    const auto last = text.rfind('\n');
    text.erase(last == std::string::npos ? 0 : last + 1);
    writeFileAtomic(path, text, true, "train");
  }
  if (text.find_first_not_of(" \t\r\n") == std::string::npos) return;  // empty: openCsv writes the header
  const CsvTable table = CsvTable::read(path, "train");
  table.require({key});
  std::vector<std::string> columns;
  for (const auto c : split(header, ',')) columns.emplace_back(c);
  for (const auto& c : table.columns())
    if (std::find(columns.begin(), columns.end(), c) == columns.end())
      throw Error("train",
                  path.string() + ": column " + c + " is not one this cvml-train writes; not resuming over it");
  std::string out = std::string(header) + "\n";
  for (std::size_t r = 0; r < table.rows(); ++r) {
    if (table.integer(r, key) > limit) continue;
    for (std::size_t i = 0; i < columns.size(); ++i)
      out += (i ? "," : "") + (table.has(columns[i]) ? csvField(table.text(r, columns[i])) : std::string("nan"));
    out += "\n";
  }
  writeFileAtomic(path, out, true, "train");
}

class Log {
 public:
  explicit Log(const fs::path& path) : out_(path, std::ios::app) {}
  template <typename... A>
  void info(spdlog::format_string_t<A...> fmt, A&&... args) {
    const std::string s = fmt::format(fmt, std::forward<A>(args)...);
    log::info("{}", s);
    out_ << s << "\n";
    out_.flush();
  }

 private:
  std::ofstream out_;
};

struct Validation {
  double mean_m = std::nan(""), median_m = std::nan(""), mean_prob = std::nan(""), cvr_sigma_px = std::nan("");
  double temperature = std::nan("");  // the network's: metrics.hpp, TemperatureFit
};

// Holds a weight average's values in the model while it lives (no average: does nothing).
class AverageSwapped {
 public:
  explicit AverageSwapped(WeightAverage* average) : average_(average) {
    if (average_) average_->swap();
  }
  ~AverageSwapped() {
    if (average_) average_->swap();
  }
  AverageSwapped(const AverageSwapped&) = delete;
  AverageSwapped& operator=(const AverageSwapped&) = delete;

 private:
  WeightAverage* average_;
};

constexpr const char* kStepsHeader = "epoch,step,batch,loss,loss_out,loss_sim,samples_per_s,stall,lr";
constexpr const char* kEpochsHeader =
    "epoch,steps,train_loss,val_mean_m,val_median_m,val_mean_prob_gt,cvr_sigma_px,val_temperature,seconds";

}  // namespace

TrainResult runTraining(const TrainOptions& opt) {
  const TrainConfig& c = opt.config;
  c.check();
  const fs::path& dir = opt.run_dir;
  const fs::path ckpt_path = dir / "checkpoint.pt";
  if (opt.resume) {
    if (!fs::is_regular_file(ckpt_path)) throw Error("train", dir.string() + ": no checkpoint.pt to resume from");
  } else if (fs::exists(dir)) {
    if (!opt.overwrite)
      throw Error("train", dir.string() + " exists (use --overwrite to replace it or --resume to continue)");
    if (!fs::is_regular_file(dir / "config.toml"))
      throw Error("train", dir.string() + " exists and is not a cvml-train run folder; refusing to replace it");
    fs::remove_all(dir);
  }
  const bool cuda = c.train.device == "cuda";
  if (cuda && !torch::cuda::is_available())
    throw Error("train", "train.device = cuda, but this LibTorch has no usable CUDA");

  // Data first: the loaders fork their workers before LibTorch starts any thread.
  const bool cvr = c.model.arch == "cvr";
  loader::LoaderOptions lo;
  lo.workers = c.data.workers;
  lo.prefetch = c.data.prefetch;
  lo.batch_size = c.train.batch_size;
  lo.seed = c.train.seed;
  loader::Loader train_loader(makeDataset(c, {c.data.train, true}), lo);
  std::unique_ptr<loader::Loader> val_loader;
  if (!c.data.val.empty()) {
    loader::LoaderOptions vo = lo;
    vo.shuffle = false;
    vo.drop_last = false;
    val_loader = std::make_unique<loader::Loader>(makeDataset(c, {c.data.val, false}), vo);
  }

  if (!opt.resume) fs::create_directories(dir);
  writeFileAtomic(dir / "config.toml", c.toToml(), true, "train");
  Log out(dir / "log.txt");
  if (c.train.threads > 0) at::set_num_threads(c.train.threads);
  torch::manual_seed(c.train.seed);
  const torch::Device device = cuda ? torch::kCUDA : torch::kCPU;
  const ModelOptions mo = modelOptions(c);
  std::shared_ptr<torch::nn::Module> model;
  CrossViewNet net{nullptr};
  CvrNet cvr_net{nullptr};
  if (cvr) {
    cvr_net = CvrNet(mo);
    model = cvr_net.ptr();
  } else {
    net = CrossViewNet(mo);
    model = net.ptr();
  }
  if (!c.model.weights.empty()) {
    if (cvr)
      loadImageNetVgg16(c.model.weights, cvr_net->vgg_ground, cvr_net->vgg_sat);
    else
      loadImageNetVgg16(c.model.weights, net->vgg_ground, net->vgg_sat);
  }
  model->to(device);
  // NHWC on CPU (model.hpp: oneDNN's kernels); before the optimizer sees the parameters.
  if (cvr)
    cvr_net->setChannelsLast(!cuda);
  else
    net->setChannelsLast(!cuda);
  torch::optim::Adam adam(model->parameters(), torch::optim::AdamOptions(c.train.lr));
  // train.ema_decay: validation and the saved weights are the average's, Adam steps the raw weights.
  std::unique_ptr<WeightAverage> average;
  if (c.train.ema_decay > 0) average = std::make_unique<WeightAverage>(*model, c.train.ema_decay);
  Checkpoint state;
  if (opt.resume) {
    state = loadCheckpoint(ckpt_path, *model, adam, average.get());
    truncateCsv(dir / "metrics_steps.csv", "step", state.step, kStepsHeader);
    truncateCsv(dir / "metrics_epochs.csv", "epoch", state.epoch - 1, kEpochsHeader);
    out.info("train: resuming {} at epoch {}, batch {} (step {})", dir.string(), state.epoch, state.batch, state.step);
  }
  // Headers whenever a file is new or empty (a run killed before its first flush left none).
  const auto openCsv = [&](const fs::path& p, const char* header) {
    const bool fresh = !fs::exists(p) || fs::file_size(p) == 0;
    std::ofstream f(p, std::ios::app);
    if (fresh) f << header << "\n" << std::flush;
    return f;
  };
  std::ofstream steps_csv = openCsv(dir / "metrics_steps.csv", kStepsHeader);
  std::ofstream epochs_csv = openCsv(dir / "metrics_epochs.csv", kEpochsHeader);
  out.info("train: {} ({} parameters), {} training samples in {} batches of {}{}{}",
           cvr ? "CVR" : "the paper's network", parameterCount(*model),
           train_loader.batchesPerEpoch() * static_cast<std::size_t>(lo.batch_size), train_loader.batchesPerEpoch(),
           lo.batch_size, val_loader ? "" : ", no validation split",
           !cvr && c.train.orientation_negatives > 0
               ? fmt::format(", {} turned {} of {} as negatives (right-angle share {:g})",
                             c.train.orientation_negatives, c.train.orientation_negatives == 1 ? "copy" : "copies",
                             c.train.orientation_negatives_fraction == 1
                                 ? std::string("each panorama")
                                 : fmt::format("{} of each batch's {} panoramas",
                                               turnedSamples(c.train.orientation_negatives_fraction, lo.batch_size),
                                               lo.batch_size),
                             c.train.orientation_right_angle_share)
               : std::string());

  const auto prev_int = std::signal(SIGINT, onStopSignal);
  const auto prev_term = std::signal(SIGTERM, onStopSignal);
  struct Restore {
    decltype(prev_int) i, t;
    ~Restore() {
      std::signal(SIGINT, i);
      std::signal(SIGTERM, t);
    }
  } restore{prev_int, prev_term};
  g_stop_signal = 0;

  const auto norm = loader::parseNormalization(c.data.normalization);
  const std::int64_t L = c.model.satellite_size;
  // The heat map: k L x k L cells of 1 / k px (model.output_subpixels k; k = 1 the paper's). Cameras
  // and sigmas in map cells are k times those in satellite pixels, metres per cell 1 / k of m/px.
  const std::int64_t k_sub = heatmapSubpixels(c), L_map = L * k_sub;
  TrainResult result;
  double wait_total = 0, time_total = 0, last_loss = std::nan("");
  const std::size_t per_epoch = c.train.steps_per_epoch > 0
                                    ? std::min<std::size_t>(train_loader.batchesPerEpoch(), c.train.steps_per_epoch)
                                    : train_loader.batchesPerEpoch();
  const std::int64_t horizon = c.train.schedule_steps > 0
                                   ? c.train.schedule_steps
                                   : static_cast<std::int64_t>(c.train.epochs) * static_cast<std::int64_t>(per_epoch);
  if (c.train.lr_schedule == "cosine") {
    const double d = c.train.lr_decay_start;
    const std::string span =
        c.train.schedule_clock == "time"
            ? fmt::format("{:g} to {:g} s of this session's {:g} s time limit", d * c.train.time_limit_s,
                          c.train.time_limit_s, c.train.time_limit_s)
            : fmt::format("steps {} to {}", std::llround(d * static_cast<double>(horizon)), horizon);
    out.info("train: Adam's rate {:g}, a cosine down to {:g} over {}", c.train.lr, c.train.lr * c.train.lr_final, span);
  }
  // The heat-map target's sigma: constant (the loader's target) or narrowing with the rate.
  const double sigma0 = c.train.target_sigma_px > 0 ? c.train.target_sigma_px : loader::defaultTargetSigma(L);
  const bool sigma_scheduled = !cvr && c.train.target_sigma_final_px > 0;
  if (sigma_scheduled)
    out.info("train: the heat-map target's sigma {:g} px, then with the rate's cosine down to {:g} px", sigma0,
             c.train.target_sigma_final_px);
  if (!cvr && c.train.beta_final > 0)
    out.info("train: L_sim's weight beta {:g}, then with the rate's cosine geometrically down to {:g}", c.train.beta,
             c.train.beta_final);
  if (k_sub > 1)
    out.info("train: the heat map is {} x {} cells of 1/{} px (model.output_subpixels)", L_map, L_map, k_sub);
  // Mixed precision (train.precision): the training forward passes only; validation in float32.
  const bool bf16 = trainsInBf16(c.train, c.train.device);
  if (c.train.precision != "fp32")
    out.info("train: {}", bf16 ? fmt::format("mixed precision, bfloat16 autocast in the training passes{}",
                                             c.train.precision == "auto" ? " (this CPU has bfloat16 instructions)" : "")
                               : std::string(cuda ? "float32 (precision auto stays float32 on CUDA: ask for bf16)"
                                                  : "float32 (precision auto: this CPU has no bfloat16 instructions)"));
  if (average)
    out.info(
        "train: validation and the saved weights are an exponential moving average of the weights (decay {:g}, "
        "~{:.0f} steps)",
        c.train.ema_decay, 1 / (1 - c.train.ema_decay));
  const auto t_session = Clock::now();
  bool out_of_time = false;
  for (std::int64_t epoch = state.epoch; epoch < c.train.epochs && !out_of_time; ++epoch) {
    const auto t_epoch = Clock::now();
    train_loader.start({static_cast<std::uint64_t>(epoch), static_cast<std::uint64_t>(state.batch)});
    model->train();
    Progress progress("train epoch " + std::to_string(epoch), per_epoch);
    progress.add(static_cast<std::uint64_t>(state.batch));
    if (state.batch == 0) state.loss_sum = 0, state.loss_n = 0;
    for (std::size_t b = static_cast<std::size_t>(state.batch); b < per_epoch; ++b) {
      const auto t0 = Clock::now();
      auto batch = train_loader.next();
      if (!batch) break;
      const double wait = since(t0);
      const TorchBatch tb = toTorch(*batch);
      // This step's place in the schedules (the rate's, the target's sigma): from the step count
      // alone (a resumed run follows the same schedule), or on the time limit's clock
      // (schedule_clock = "time").
      const double schedule_at = c.train.lr_schedule == "constant"  ? 0.0
                                 : c.train.schedule_clock == "time" ? since(t_session) / c.train.time_limit_s
                                                                    : scheduleProgress(state.step, horizon);
      const torch::Tensor ground = normaliseImages(tb["ground"], norm).to(device);
      const torch::Tensor sat = normaliseImages(tb["satellite"], norm).to(device);
      torch::Tensor loss, l_out, l_sim;
      if (cvr) {
        torch::Tensor pred;
        {
          const Bf16Autocast mixed(bf16, device);
          pred = cvr_net->forward(ground, sat);
        }
        loss = l_out = cvrLoss(pred, tb["cam"].to(device).to(torch::kFloat), L);
        l_sim = torch::zeros({});
      } else {
        // The loader's target (on the k L x k L map already: makeDataset), or, with a scheduled
        // sigma (target_sigma_final_px), one made here from the batch's cameras at this step's sigma.
        const double sigma_px = sigma_scheduled ? scheduledTargetSigmaAt(c.train, schedule_at, sigma0) : sigma0;
        const double k = static_cast<double>(k_sub);
        const torch::Tensor target =
            sigma_scheduled ? heatmapTargets(tb["cam"].to(torch::kDouble) * k, L_map, sigma_px * k).to(device)
                            : tb["target"].to(device);
        const int K = c.train.orientation_negatives;
        NetOutput o;
        if (K > 0) {
          // The turns of this step from (seed, step) alone: a resumed run draws the same ones.
          Pcg32 rng =
              Pcg32::forKey(c.train.seed ^ fnv1a64("orientation_negatives"), static_cast<std::uint64_t>(state.step));
          // The first `turned` panoramas get the K negatives (all of them at fraction 1).
          const std::int64_t B = sat.size(0), turned = turnedSamples(c.train.orientation_negatives_fraction, B);
          torch::Tensor rows =
              orientationNegatives(ground.narrow(0, 0, turned), K, rng, c.train.orientation_right_angle_share).ground;
          if (turned < B) rows = torch::cat({rows, ground.narrow(0, turned, B - turned)});
          std::vector<std::int64_t> per_patch(static_cast<std::size_t>(B), 1);
          std::fill_n(per_patch.begin(), turned, K + 1);
          {
            const Bf16Autocast mixed(bf16, device);
            o = net->forward(rows, sat, per_patch);
          }
          l_out = heatmapLoss(o.logits, target, TurnedRows{turned, K + 1});
          l_sim = infoNceLoss(o.matching, target, TurnedRows{turned, K + 1}, c.train.temperature);
        } else {
          {
            const Bf16Autocast mixed(bf16, device);
            o = net->forward(ground, sat);
          }
          l_out = heatmapLoss(o.logits, target);
          l_sim = infoNceLoss(o.matching, target, c.train.temperature);
        }
        loss = l_out + scheduledBetaAt(c.train, schedule_at) * l_sim;
      }
      const double lr = scheduledLrAt(c.train, schedule_at);
      for (auto& group : adam.param_groups()) static_cast<torch::optim::AdamOptions&>(group.options()).lr(lr);
      adam.zero_grad();
      loss.backward();
      adam.step();
      if (average) average->update(state.step);  // state.step: the steps taken before this one
      const double secs = since(t0);
      wait_total += wait;
      time_total += secs;
      ++state.step;
      last_loss = loss.item<double>();
      if (!std::isfinite(last_loss))
        throw Error("train", "the loss became " + formatDouble(last_loss) + " at step " + std::to_string(state.step) +
                                 " (lower train.lr?)");
      state.loss_sum += last_loss;
      ++state.loss_n;
      steps_csv << epoch << "," << state.step << "," << b << "," << formatDouble(last_loss) << ","
                << formatDouble(l_out.item<double>()) << "," << formatDouble(l_sim.item<double>()) << ","
                << formatDouble(batch->size / secs) << "," << formatDouble(wait / secs) << "," << formatDouble(lr)
                << "\n";
      char detail[128];
      std::snprintf(detail, sizeof detail, "loss %.4g, %.1f samples/s, stall %.1f %%", last_loss, batch->size / secs,
                    100 * wait_total / time_total);
      progress.setDetail(detail);
      progress.add();
      state.batch = static_cast<std::int64_t>(b) + 1;
      const bool stop = g_stop_signal.load() != 0;
      if ((c.train.checkpoint_every > 0 && state.step % c.train.checkpoint_every == 0) || stop) {
        steps_csv.flush();
        state.epoch = epoch;
        saveCheckpoint(ckpt_path, *model, adam, average.get(), state);
      }
      if (stop) {
        progress.finish();
        throw Error("train", std::string("interrupted by ") + (g_stop_signal == SIGINT ? "SIGINT" : "SIGTERM") +
                                 " at step " + std::to_string(state.step) + "; continue with --resume");
      }
      if (c.train.time_limit_s > 0 && since(t_session) >= c.train.time_limit_s) {
        out_of_time = true;
        break;
      }
    }
    progress.finish();

    // Validation: mean / median metres, probability at the ground truth (CVR: its RMS error too), of
    // the weights that are saved: the average's with train.ema_decay (swapped in up to best_weights.pt).
    // train.val_every: every val_every-th epoch, and always the run's last (its epochs count or the
    // time limit reached), so that the last and best weights are validated ones.
    const bool last_epoch = out_of_time || epoch + 1 >= c.train.epochs;
    const bool validated = val_loader && (last_epoch || (epoch + 1) % c.train.val_every == 0);
    std::optional<AverageSwapped> averaged;
    averaged.emplace(average.get());
    Validation v;
    if (validated) {
      model->eval();
      torch::NoGradGuard ng;
      val_loader->start({0, 0});
      std::vector<double> errors, probs;
      TemperatureFit temperature;
      double sq = 0;
      std::size_t nb = 0;
      while (auto batch = val_loader->next()) {
        if (c.train.val_batches > 0 && nb++ >= static_cast<std::size_t>(c.train.val_batches)) break;
        const TorchBatch tb = toTorch(*batch);
        const torch::Tensor ground = normaliseImages(tb["ground"], norm).to(device);
        const torch::Tensor sat = normaliseImages(tb["satellite"], norm).to(device);
        const torch::Tensor cam = tb["cam"].to(torch::kDouble);
        const torch::Tensor mpp = tb["mpp"].to(torch::kDouble).flatten();
        if (cvr) {
          const torch::Tensor pred = (cvr_net->forward(ground, sat).to(torch::kCPU).to(torch::kDouble) + 1) * (L / 2.0);
          const torch::Tensor d = (pred - cam).pow(2).sum(1);
          sq += d.sum().item<double>();
          const torch::Tensor e = d.sqrt() * mpp;
          for (std::int64_t i = 0; i < e.size(0); ++i) errors.push_back(e[i].item<double>());
        } else {
          const torch::Tensor logits = net->forward(ground, sat).logits.to(torch::kCPU);
          const torch::Tensor maps = torch::softmax(logits.flatten(1).to(torch::kDouble), 1).view(logits.sizes());
          const torch::Tensor cam_cells = cam * static_cast<double>(k_sub);
          const LocalizationMetrics m = localizationMetrics(maps, cam_cells, mpp / static_cast<double>(k_sub));
          errors.insert(errors.end(), m.error_m.begin(), m.error_m.end());
          probs.insert(probs.end(), m.prob_at_gt.begin(), m.prob_at_gt.end());
          temperature.add(logits, cam_cells);
        }
      }
      if (!errors.empty()) {
        double s = 0;
        for (double e : errors) s += e;
        v.mean_m = s / errors.size();
        std::vector<double> sorted = errors;
        std::sort(sorted.begin(), sorted.end());
        const std::size_t n = sorted.size();
        v.median_m = n % 2 ? sorted[n / 2] : 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]);
        if (!probs.empty()) {
          double p = 0;
          for (double x : probs) p += x;
          v.mean_prob = p / probs.size();
        }
        if (cvr) v.cvr_sigma_px = std::sqrt(sq / errors.size() / 2);  // per-axis RMS: an isotropic Gaussian's sigma
        v.temperature = temperature.temperature();
      }
    }
    const double train_loss = state.loss_n ? state.loss_sum / state.loss_n : std::nan("");
    epochs_csv << epoch << "," << state.step << "," << formatDouble(train_loss) << "," << formatDouble(v.mean_m) << ","
               << formatDouble(v.median_m) << "," << formatDouble(v.mean_prob) << "," << formatDouble(v.cvr_sigma_px)
               << "," << formatDouble(v.temperature) << "," << formatDouble(since(t_epoch)) << "\n";
    epochs_csv.flush();
    if (val_loader && !validated)
      out.info("train: epoch {}: train loss {:.5g} (validation every {} epochs)", epoch, train_loss, c.train.val_every);
    else
      out.info("train: epoch {}: train loss {:.5g}; validation mean {:.3f} m, median {:.3f} m, prob@GT {:.3g}{}", epoch,
               train_loss, v.mean_m, v.median_m, v.mean_prob,
               std::isfinite(v.temperature) ? fmt::format(", temperature {:.3g}", v.temperature) : std::string());
    if (std::isfinite(v.mean_m) && v.mean_m < state.best) {
      state.best = v.mean_m;
      state.best_epoch = epoch;
      state.bad_epochs = 0;
      saveStateDict(*model, dir / "best_weights.pt");
    } else if (validated || !val_loader) {
      ++state.bad_epochs;  // early_stop counts validations (and epochs, without a validation split)
    }
    averaged.reset();  // the raw weights again: the checkpoint's, and the next epoch's to step
    state.epoch = epoch + 1;
    state.batch = 0;
    steps_csv.flush();
    saveCheckpoint(ckpt_path, *model, adam, average.get(), state);
    if (out_of_time)
      out.info("train: the time limit of {} s is reached after {} steps (epoch {} ended early)", c.train.time_limit_s,
               state.step, epoch);
    if (c.train.early_stop > 0 && state.bad_epochs >= c.train.early_stop) {
      out.info("train: early stop after {} validations without a better validation error", state.bad_epochs);
      break;
    }
  }
  if (average) average->swap();  // the saved weights are the average's; the model is not stepped again
  saveStateDict(*model, dir / "last_weights.pt");
  if (state.best_epoch < 0 && !fs::exists(dir / "best_weights.pt")) saveStateDict(*model, dir / "best_weights.pt");
  result.epochs = static_cast<int>(state.epoch);
  result.steps = state.step;
  result.best_epoch = static_cast<int>(state.best_epoch);
  result.best_val_mean_m = std::isfinite(state.best) ? state.best : std::nan("");
  result.last_train_loss = last_loss;
  result.stall_fraction = time_total > 0 ? wait_total / time_total : 0;
  out.info("train: done, {} steps; best validation mean error {:.3f} m (epoch {}); data stall {:.1f} %", result.steps,
           result.best_val_mean_m, result.best_epoch, 100 * result.stall_fraction);
  return result;
}

}  // namespace cvml::train
