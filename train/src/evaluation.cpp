#include "cvml/train/evaluation.hpp"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/atomic_output.hpp"
#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/text.hpp"
#include "cvml/geo/raster.hpp"
#include "cvml/loader/datasets.hpp"
#include "cvml/loader/loader.hpp"
#include "cvml/train/data.hpp"
#include "cvml/train/eval_stats.hpp"
#include "cvml/train/metrics.hpp"
#include "cvml/train/model.hpp"
#include "cvml/train/torch_batch.hpp"
#include "cvml/train/weights.hpp"
#include "figures.hpp"

namespace fs = std::filesystem;

namespace cvml::train {

void EvalOptions::check() const {
  if (run.empty()) throw Error("eval", "no run folder given");
  if (splits.empty()) throw Error("eval", "no test split given (--split)");
  if (output.empty()) throw Error("eval", "no report folder given (-o)");
  if (batch_size < 1 || batch_size > 4096) throw Error("eval", "--batch-size must be within 1 .. 4096");
  if (workers < 0 || workers > 256) throw Error("eval", "--workers must be within 0 .. 256");
  if (figure_cases < 0 || figure_cases > 100) throw Error("eval", "--figure-cases must be within 0 .. 100");
  for (double x : heading_noise)
    if (!(x > 0 && x <= 180)) throw Error("eval", "--heading-noise values must be within (0, 180] deg");
  if (device != "cpu" && device != "cuda") throw Error("eval", "--device must be cpu or cuda");
  if (!(temperature >= 0 && temperature <= 1000))
    throw Error("eval", "--temperature must be within 0 .. 1000 (0: the run's own)");
}

namespace {

// ------------------------------------------------------------------ a trained run

struct RunModel {
  fs::path dir, weights_file;
  TrainConfig config;
  bool cvr = false;
  CrossViewNet net{nullptr};
  CvrNet cvr_net{nullptr};
  double sigma_px = std::nan("");  // CVR: its validation sigma
  // The network: its heat maps are softmax(logits / temperature); where the value came from.
  double temperature = 1;
  std::string temperature_source = "uncalibrated";
  torch::Device device{torch::kCPU};
  // The heat map's cells per satellite pixel and axis (model.output_subpixels; 1 for CVR).
  int subpixels() const { return heatmapSubpixels(config); }

  RunModel(const fs::path& run, const std::string& weights, torch::Device dev) : dir(run), device(dev) {
    if (!fs::is_directory(run)) throw Error("eval", run.string() + ": no such run folder");
    if (!fs::is_regular_file(run / "config.toml"))
      throw Error("eval", run.string() + ": not a cvml-train run folder (no config.toml)");
    config = TrainConfig::load(run / "config.toml", {});
    cvr = config.model.arch == "cvr";
    if (weights == "best" || weights == "last") {
      weights_file = run / (weights + "_weights.pt");
      if (!fs::is_regular_file(weights_file))
        throw Error("eval", run.string() + ": no " + weights_file.filename().string() +
                                " (the run has not finished an epoch; train it or --resume it first)");
    } else {
      weights_file = weights;
      if (!fs::is_regular_file(weights_file)) throw Error("eval", weights + ": no such weights file");
    }
    torch::manual_seed(0);
    const ModelOptions mo = modelOptions(config);
    if (cvr) {
      cvr_net = CvrNet(mo);
      loadStateDict(*cvr_net, weights_file);
      cvr_net->to(device);
      cvr_net->setChannelsLast(device.is_cpu());
      cvr_net->eval();
      sigma_px = readEpochValue("cvr_sigma_px", weights == "last");
      if (!(sigma_px > 0) || !std::isfinite(sigma_px))
        throw Error("eval", (dir / "metrics_epochs.csv").string() +
                                ": no validation sigma for CVR (train it with a validation split)");
    } else {
      net = CrossViewNet(mo);
      loadStateDict(*net, weights_file);
      net->to(device);
      net->setChannelsLast(device.is_cpu());
      net->eval();
    }
  }

  // A metrics_epochs.csv value of the epoch whose weights these are (best: the lowest validation
  // mean error; last: the last epoch); NaN where the column is absent (an older run) or the epoch
  // recorded none. CVR's Gaussian sigma (cvr_sigma_px) and the network's temperature come from it.
  double readEpochValue(const std::string& column, bool last) const {
    const fs::path csv = dir / "metrics_epochs.csv";
    if (!fs::is_regular_file(csv)) throw Error("eval", csv.string() + ": missing (the run's validation figures)");
    const CsvTable t = CsvTable::read(csv, "eval");
    t.require({"val_mean_m"});
    if (!t.has(column)) return std::nan("");
    double best = std::numeric_limits<double>::infinity(), value = std::nan("");
    for (std::size_t r = 0; r < t.rows(); ++r) {
      double m = 0, x = 0;  // "nan" (an epoch without validation) is skipped
      if (!tryParseDouble(t.text(r, "val_mean_m"), m) || !std::isfinite(m)) continue;
      if (!tryParseDouble(t.text(r, column), x)) x = std::nan("");
      if (last || m < best) best = m, value = x;
    }
    return value;
  }

  torch::Tensor rawLogits(const torch::Tensor& g, const torch::Tensor& s) {
    return net->forward(g.to(device), s.to(device)).logits.to(torch::kCPU);
  }
  // Raw logits to calibrated ones: every heat map cvml-eval reports is the softmax of these.
  torch::Tensor calibrated(const torch::Tensor& z) const { return temperature == 1 ? z : z / temperature; }
  torch::Tensor logits(const torch::Tensor& g, const torch::Tensor& s) { return calibrated(rawLogits(g, s)); }
  // CVR's point in satellite pixels [B, 2] (float64).
  torch::Tensor point(const torch::Tensor& g, const torch::Tensor& s) {
    const double half = config.model.satellite_size / 2.0;
    return (cvr_net->forward(g.to(device), s.to(device)).to(torch::kCPU).to(torch::kDouble) + 1) * half;
  }
};

void checkSameInputs(const TrainConfig& a, const TrainConfig& b, const fs::path& b_run) {
  const bool same = a.data.dataset == b.data.dataset && a.model.satellite_size == b.model.satellite_size &&
                    a.data.ground_width == b.data.ground_width && a.data.ground_height == b.data.ground_height &&
                    a.data.normalization == b.data.normalization;
  if (!same)
    throw Error("eval", b_run.string() +
                            ": the CVR run's inputs (dataset, satellite size, ground size, "
                            "normalisation) differ from the evaluated run's");
}

// ------------------------------------------------------------------ per-sample results

// Positions in satellite pixels (pixel-corner frame), whatever the heat map's cell size; prob and
// peak are probabilities of the heat map's cells (1 / k px wide at model.output_subpixels k).
struct Sample {
  std::int64_t index = 0;
  std::string name;
  double tx = 0, ty = 0, mpp = 0, heading = 0;
  std::int64_t orientation = -1;
  double ox = std::nan(""), oy = std::nan(""), prob = std::nan(""), peak = std::nan("");  // ours
  double prob_raw = std::nan("");               // ours, the uncalibrated map's (T = 1)
  double cx = std::nan(""), cy = std::nan("");  // CVR
};

std::string sampleName(const loader::Dataset& d, std::size_t index) {
  if (const auto* v = dynamic_cast<const loader::VigorDataset*>(&d)) {
    const auto w = v->locate(index);
    const auto& line = v->entries().at(w.line).line;
    return line.panorama + " @ " + line.pairs[static_cast<std::size_t>(w.pair)].satellite;
  }
  if (const auto* r = dynamic_cast<const loader::RobotCarDataset*>(&d)) {
    const std::size_t per = r->size() / std::max<std::size_t>(1, r->poses().size());
    return r->poses().at(index / std::max<std::size_t>(1, per)).ground;
  }
  return std::to_string(index);
}

std::shared_ptr<loader::Dataset> firstN(std::shared_ptr<loader::Dataset> d, std::size_t n) {
  if (n == 0 || n >= d->size()) return d;
  std::vector<std::size_t> idx(n);
  for (std::size_t i = 0; i < n; ++i) idx[i] = i;
  return std::make_shared<loader::SubsetDataset>(std::move(d), std::move(idx));
}

loader::LoaderOptions loaderOptions(const EvalOptions& o, const TrainConfig& c, int batch) {
  loader::LoaderOptions lo;
  lo.workers = o.workers;
  lo.batch_size = batch;
  lo.shuffle = false;
  lo.drop_last = false;
  lo.seed = c.train.seed;
  return lo;
}

// The network's temperature: --temperature if given; else the val_temperature cvml-train recorded
// for the epoch of the weights evaluated; else (a run from before 2026-12-20, or weights given as a
// file) fitted here on the run's own validation split, as cvml-train fits it; else (no validation
// split) 1, the raw maps.
void calibrate(RunModel& m, const EvalOptions& o) {
  if (o.temperature > 0) {
    m.temperature = o.temperature;
    m.temperature_source = o.temperature == 1 ? "--temperature 1: the raw maps" : "--temperature";
    return;
  }
  if (o.weights == "best" || o.weights == "last") {
    const double t = m.readEpochValue("val_temperature", o.weights == "last");
    if (t > 0 && std::isfinite(t)) {
      m.temperature = t;
      m.temperature_source = "the run's maximum-likelihood temperature on its validation split (metrics_epochs.csv)";
      return;
    }
  }
  const TrainConfig& c = m.config;
  if (c.data.val.empty()) {
    m.temperature = 1;
    m.temperature_source = "uncalibrated: the run has no validation split";
    return;
  }
  std::shared_ptr<loader::Dataset> d;
  try {
    d = makeDataset(c, {c.data.val, false});
  } catch (const Error& e) {
    throw Error("eval", c.data.val +
                            ": the run's validation split, needed to fit its heat maps' temperature (or "
                            "give --temperature 1 for the raw maps): " +
                            e.what());
  }
  // In the trainer's batches, so that train.val_batches limits it to the samples its validation saw.
  loader::Loader ld(d, loaderOptions(o, c, c.train.batch_size));
  const auto norm = loader::parseNormalization(c.data.normalization);
  Progress progress("eval temperature on validation", d->size());
  torch::NoGradGuard no_grad;
  TemperatureFit fit;
  std::size_t nb = 0;
  while (auto batch = ld.next()) {
    if (c.train.val_batches > 0 && nb++ >= static_cast<std::size_t>(c.train.val_batches)) break;
    const TorchBatch tb = toTorch(*batch);
    fit.add(m.rawLogits(normaliseImages(tb["ground"], norm), normaliseImages(tb["satellite"], norm)),
            tb["cam"].to(torch::kDouble) * static_cast<double>(m.subpixels()));
    progress.add(static_cast<std::uint64_t>(batch->size));
  }
  progress.finish();
  const double t = fit.temperature();
  if (!(t > 0 && std::isfinite(t))) {
    m.temperature = 1;
    m.temperature_source = "uncalibrated: no validation sample with its camera inside the map";
    return;
  }
  m.temperature = t;
  m.temperature_source = "maximum-likelihood temperature fitted by cvml-eval on the run's validation split (" +
                         std::to_string(fit.samples()) + " samples)";
}

struct Nets {
  RunModel* ours = nullptr;
  RunModel* cvr = nullptr;
  const TrainConfig& data() const { return ours ? ours->config : cvr->config; }
};

// One pass over a dataset: every sample's truth, our heat map's mode / prob@GT / peak, CVR's point.
std::vector<Sample> localize(Nets nets, const EvalOptions& o, const DatasetRequest& req, const std::string& label,
                             const std::string& split_label) {
  const TrainConfig& c = nets.data();
  auto base = makeDataset(c, req);
  auto dataset = firstN(base, o.max_samples);
  loader::Loader ld(dataset, loaderOptions(o, c, o.batch_size));
  const auto norm = loader::parseNormalization(c.data.normalization);
  std::vector<Sample> out;
  out.reserve(dataset->size());
  Progress progress("eval " + split_label + " " + label, dataset->size());
  torch::NoGradGuard no_grad;
  while (auto batch = ld.next()) {
    const TorchBatch tb = toTorch(*batch);
    const torch::Tensor g = normaliseImages(tb["ground"], norm), s = normaliseImages(tb["satellite"], norm);
    const torch::Tensor cam = tb["cam"].to(torch::kDouble), mpp = tb["mpp"].to(torch::kDouble).flatten();
    const torch::Tensor heading = tb["heading"].to(torch::kDouble).flatten(), orient = tb["orientation"].flatten();
    const torch::Tensor index = tb["index"].flatten();
    const std::size_t first = out.size();
    for (int i = 0; i < batch->size; ++i) {
      Sample r;
      r.index = index[i].item<std::int64_t>();
      r.tx = cam[i][0].item<double>();
      r.ty = cam[i][1].item<double>();
      r.mpp = mpp[i].item<double>();
      r.heading = heading[i].item<double>();
      r.orientation = orient[i].item<std::int64_t>();
      out.push_back(r);
    }
    if (nets.ours) {
      const torch::Tensor z = nets.ours->rawLogits(g, s).to(torch::kDouble);
      const torch::Tensor maps = torch::softmax(nets.ours->calibrated(z).flatten(1), 1).view(z.sizes());
      const torch::Tensor raw = nets.ours->temperature == 1 ? maps : torch::softmax(z.flatten(1), 1).view(z.sizes());
      // The map's cells are 1 / k px: the mode's centre and the truth's cell through k.
      const double k = nets.ours->subpixels();
      const torch::Tensor mode = heatmapMode(maps) / k;
      const torch::Tensor peak = std::get<0>(maps.flatten(1).max(1));
      const std::int64_t L_map = maps.size(1);
      for (int i = 0; i < batch->size; ++i) {
        Sample& r = out[first + i];
        r.ox = mode[i][0].item<double>();
        r.oy = mode[i][1].item<double>();
        // A semi-positive's camera may lie a few pixels outside its image: no cell, probability 0.
        const double mx = r.tx * k, my = r.ty * k;
        const bool inside = mx >= 0 && mx < L_map && my >= 0 && my < L_map;
        const std::int64_t row = static_cast<std::int64_t>(my), col = static_cast<std::int64_t>(mx);
        r.prob = inside ? maps[i][row][col].item<double>() : 0.0;
        r.prob_raw = inside ? raw[i][row][col].item<double>() : 0.0;
        r.peak = peak[i].item<double>();
      }
    }
    if (nets.cvr) {
      const torch::Tensor p = nets.cvr->point(g, s);
      for (int i = 0; i < batch->size; ++i) {
        out[first + i].cx = p[i][0].item<double>();
        out[first + i].cy = p[i][1].item<double>();
      }
    }
    progress.add(static_cast<std::uint64_t>(batch->size));
  }
  progress.finish();
  // The names after the loop, not in it: a string allocated per sample, kept, between each batch's
  // transient tensors pinned the heap's freed holes apart, and glibc's aligned allocations (LibTorch
  // and OpenCV ask for 64-byte alignment) did not fit them again: the heap grew ~1 MB per sample
  // (10000 samples, 12.5 GB). Test "eval: memory does not grow with the samples evaluated".
  for (Sample& r : out) r.name = sampleName(*base, static_cast<std::size_t>(r.index));
  return out;
}

struct Orientation {
  std::vector<int> predicted, truth;
  std::vector<double> angle_error_deg, joint_error_m;
};

// The 16-orientation test: one batch per line (VIGOR) or pose (RobotCar), one softmax over all 16
// maps, the class of the highest cell; the truth is the aligned one (heading closest to 0).
Orientation orientationTest(RunModel& ours, const EvalOptions& o, const std::string& split,
                            const std::string& split_label) {
  const TrainConfig& c = ours.config;
  DatasetRequest req;
  req.split = split;
  req.orientations = true;
  const std::size_t lines = o.orientation_samples ? o.orientation_samples : o.max_samples;
  auto dataset = firstN(makeDataset(c, req), lines * 16);
  loader::Loader ld(dataset, loaderOptions(o, c, 16));
  const auto norm = loader::parseNormalization(c.data.normalization);
  Orientation out;
  for (auto* v : {&out.predicted, &out.truth}) v->reserve(dataset->size() / 16);
  for (auto* v : {&out.angle_error_deg, &out.joint_error_m}) v->reserve(dataset->size() / 16);
  Progress progress("eval " + split_label + " orientation", dataset->size() / 16);
  torch::NoGradGuard no_grad;
  const std::int64_t k = ours.subpixels(), L_map = static_cast<std::int64_t>(c.model.satellite_size) * k;
  while (auto batch = ld.next()) {
    if (batch->size != 16)
      throw Error("eval", "orientation test: a batch of " + std::to_string(batch->size) + " samples, not 16");
    const TorchBatch tb = toTorch(*batch);
    const torch::Tensor lg = ours.logits(normaliseImages(tb["ground"], norm), normaliseImages(tb["satellite"], norm));
    const std::int64_t flat = lg.flatten().argmax().item<std::int64_t>();
    const int turn = static_cast<int>(flat / (L_map * L_map));
    const std::int64_t cell = flat % (L_map * L_map);
    const torch::Tensor heading = tb["heading"].to(torch::kDouble).flatten();
    int truth = 0;
    double best = 1e9;
    for (int j = 0; j < 16; ++j) {
      double h = std::fmod(std::fabs(heading[j].item<double>()), 360.0);
      h = std::min(h, 360.0 - h);
      if (h < best) best = h, truth = j;
    }
    const torch::Tensor cam = tb["cam"].to(torch::kDouble);
    // The cell's centre in satellite pixels.
    const double px = (static_cast<double>(cell % L_map) + 0.5) / static_cast<double>(k),
                 py = (static_cast<double>(cell / L_map) + 0.5) / static_cast<double>(k);
    const double err = std::hypot(px - cam[turn][0].item<double>(), py - cam[turn][1].item<double>()) *
                       tb["mpp"].to(torch::kDouble).flatten()[turn].item<double>();
    out.predicted.push_back(turn);
    out.truth.push_back(truth);
    out.angle_error_deg.push_back(classAngleError(turn, truth, 16));
    out.joint_error_m.push_back(err);
    progress.add();
  }
  progress.finish();
  return out;
}

// ------------------------------------------------------------------ metrics table

std::string num(double v) {
  if (std::isnan(v)) return "nan";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

struct Table {
  struct Row {
    std::string split, subset, method, metric, value;
  };
  std::vector<Row> rows;
  std::map<std::string, std::string> index;
  const std::string& add(const std::string& split, const std::string& subset, const std::string& method,
                         const std::string& metric, double v) {
    rows.push_back({split, subset, method, metric, num(v)});
    return index[split + "|" + subset + "|" + method + "|" + metric] = rows.back().value;
  }
  std::string get(const std::string& split, const std::string& subset, const std::string& method,
                  const std::string& metric) const {
    const auto it = index.find(split + "|" + subset + "|" + method + "|" + metric);
    return it == index.end() ? "–" : it->second;
  }
};

struct MethodErrors {
  std::string method;  // ours | cvr | centre
  std::vector<double> error_m, prob;
};

const std::vector<double> kRankPercents = {100, 90, 80, 70, 60, 50, 40, 30, 20, 10};
// The radii of the "within r" shares, metres.
const std::vector<double> kWithinMetres = {1, 5, 10};
std::string withinMetric(double r) {
  return "within_" + num(r) + "m";
}
std::string methodTitle(const std::string& m) {
  return m == "ours" ? "ours" : m == "cvr" ? "CVR" : m == "centre" ? "centre-only" : m;
}

// Per-method errors and probabilities of one subset (see the header for each definition). L: the
// satellite's side, px; k: the heat map's cells per px, on whose k L x k L grid the Gaussians of CVR
// and centre-only are discretised too, so that every prob@GT is that of a cell of the same size.
std::vector<MethodErrors> methodErrors(const std::vector<Sample>& s, int L, int k, bool ours, const RunModel* cvr) {
  std::vector<MethodErrors> out;
  const auto cellProbability = [&](double mx, double my, double sigma_px, const Sample& r) {
    return gaussianCellProbability(mx * k, my * k, sigma_px * k, r.tx * k, r.ty * k, L * k);
  };
  if (ours) {
    MethodErrors m{"ours", {}, {}};
    for (const auto& r : s) {
      m.error_m.push_back(std::hypot(r.ox - r.tx, r.oy - r.ty) * r.mpp);
      m.prob.push_back(r.prob);
    }
    out.push_back(std::move(m));
  }
  if (cvr) {
    MethodErrors m{"cvr", {}, {}};
    for (const auto& r : s) {
      m.error_m.push_back(std::hypot(r.cx - r.tx, r.cy - r.ty) * r.mpp);
      m.prob.push_back(cellProbability(r.cx, r.cy, cvr->sigma_px, r));
    }
    out.push_back(std::move(m));
  }
  MethodErrors m{"centre", {}, {}};
  std::vector<double> dx, dy;
  for (const auto& r : s) {
    dx.push_back(r.tx - L / 2.0);
    dy.push_back(r.ty - L / 2.0);
  }
  const double sigma = s.empty() ? 1.0 : std::max(isotropicSigma(dx, dy), 1e-3);
  for (const auto& r : s) {
    m.error_m.push_back(std::hypot(L / 2.0 - r.tx, L / 2.0 - r.ty) * r.mpp);
    m.prob.push_back(cellProbability(L / 2.0, L / 2.0, sigma, r));
  }
  out.push_back(std::move(m));
  return out;
}

// L_map: the heat map's side in cells (the uniform map's probability per cell).
void addLocalization(Table& t, const std::string& split, const std::string& subset, const std::vector<MethodErrors>& ms,
                     int L_map, const std::vector<Sample>& s) {
  for (const auto& m : ms) {
    const Summary e = summarize(m.error_m), p = summarize(m.prob);
    t.add(split, subset, m.method, "samples", static_cast<double>(e.n));
    t.add(split, subset, m.method, "mean_m", e.mean);
    t.add(split, subset, m.method, "median_m", e.median);
    t.add(split, subset, m.method, "mean_prob_gt", p.mean);
    t.add(split, subset, m.method, "median_prob_gt", p.median);
    for (double r : kWithinMetres) t.add(split, subset, m.method, withinMetric(r), shareWithin(m.error_m, r));
  }
  t.add(split, subset, "uniform", "prob_gt", 1.0 / (static_cast<double>(L_map) * L_map));
  const auto centre = std::find_if(ms.begin(), ms.end(), [](const MethodErrors& m) { return m.method == "centre"; });
  for (const auto& m : ms) {
    if (m.method == "centre") continue;
    const SignTest st = signTest(m.error_m, centre->error_m);
    t.add(split, subset, m.method, "wins_vs_centre", static_cast<double>(st.wins));
    t.add(split, subset, m.method, "pairs_vs_centre", static_cast<double>(st.n));
    t.add(split, subset, m.method, "sign_test_p", st.p_value);
  }
  if (!ms.empty() && ms.front().method == "ours") {
    std::vector<double> peak, raw;
    for (const auto& r : s) peak.push_back(r.peak), raw.push_back(r.prob_raw);
    const Summary pr = summarize(raw);
    t.add(split, subset, "ours", "mean_prob_gt_raw", pr.mean);
    t.add(split, subset, "ours", "median_prob_gt_raw", pr.median);
    for (const auto& pt : rankingCurve(ms.front().error_m, peak, kRankPercents)) {
      const std::string x = "top" + num(pt.percent);
      t.add(split, subset, "ours", x + "_mean_m", pt.errors.mean);
      t.add(split, subset, "ours", x + "_median_m", pt.errors.median);
    }
  }
}

std::string splitLabel(const std::string& split, const TrainConfig& c) {
  if (c.data.dataset != "vigor") return split;
  const fs::path p(split);
  return p.parent_path().filename().empty() ? p.stem().string()
                                            : p.parent_path().filename().string() + "/" + p.stem().string();
}

std::string slug(std::string s) {
  for (char& ch : s)
    if (!std::isalnum(static_cast<unsigned char>(ch)) && ch != '-') ch = '_';
  return s;
}

// ------------------------------------------------------------------ heat-map figures

void heatmapCases(Nets nets, const EvalOptions& o, const std::string& split, const std::vector<Sample>& samples,
                  const std::vector<double>& errors, const fs::path& fig_dir, const fs::path& geotiff_dir,
                  const std::string& split_slug, std::vector<std::string>& figure_list,
                  std::vector<std::string>& geotiff_list) {
  if (samples.empty() || o.figure_cases == 0) return;
  std::vector<std::size_t> order(samples.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return errors[a] < errors[b]; });
  const std::size_t n = order.size(), k = std::min<std::size_t>(static_cast<std::size_t>(o.figure_cases), n);
  std::vector<std::pair<std::string, std::size_t>> picks;  // (kind, position in samples)
  for (std::size_t i = 0; i < k; ++i) picks.push_back({"best", order[i]});
  for (std::size_t i = 0; i < k; ++i) picks.push_back({"median", order[std::min(n - 1, (n - k) / 2 + i)]});
  for (std::size_t i = 0; i < k; ++i) picks.push_back({"worst", order[n - 1 - i]});
  const TrainConfig& c = nets.data();
  DatasetRequest req;
  req.split = split;
  req.uint8 = true;
  std::vector<std::size_t> idx;
  for (const auto& p : picks) idx.push_back(static_cast<std::size_t>(samples[p.second].index));
  const auto base = makeDataset(c, req);
  const auto* robotcar = dynamic_cast<const loader::RobotCarDataset*>(base.get());
  if (o.geotiff && !robotcar)
    throw Error("eval", "--geotiff needs samples cut from a georeferenced mosaic (RobotCar runs)");
  auto subset = std::make_shared<loader::SubsetDataset>(base, idx);
  EvalOptions one = o;
  one.workers = 0;
  loader::Loader ld(subset, loaderOptions(one, c, 1));
  const auto norm = loader::parseNormalization(c.data.normalization);
  const int L = c.model.satellite_size, gw = c.data.ground_width, gh = c.data.ground_height;
  torch::NoGradGuard no_grad;
  std::map<std::string, int> count;
  for (const auto& p : picks) {
    auto batch = ld.next();
    if (!batch) throw Error("eval", "heat-map figures: the subset ended early");
    const TorchBatch tb = toTorch(*batch);
    const Sample& s = samples[p.second];
    figures::HeatmapCase hc;
    hc.size = L;
    hc.map_subpixels = nets.ours ? nets.ours->subpixels() : 1;
    hc.ground_width = gw;
    hc.ground_height = gh;
    const torch::Tensor graw = tb["ground"].contiguous(), sraw = tb["satellite"].contiguous();
    hc.ground_rgb.assign(graw.data_ptr<std::uint8_t>(), graw.data_ptr<std::uint8_t>() + graw.numel());
    hc.satellite_rgb.assign(sraw.data_ptr<std::uint8_t>(), sraw.data_ptr<std::uint8_t>() + sraw.numel());
    hc.true_x = s.tx;
    hc.true_y = s.ty;
    if (nets.ours) {
      const torch::Tensor lg = nets.ours->logits(normaliseImages(graw, norm), normaliseImages(sraw, norm));
      const torch::Tensor lp =
          (torch::log_softmax(lg.flatten(1).to(torch::kDouble), 1) / std::log(10.0)).to(torch::kFloat).contiguous();
      hc.log10_prob.assign(lp.data_ptr<float>(), lp.data_ptr<float>() + lp.numel());
      hc.ours_x = s.ox;
      hc.ours_y = s.oy;
      if (o.geotiff) {
        // The heat map on the patch's georeference: world <- map pixels <- patch pixels <- heat-map
        // cells (1 / k patch pixels each).
        const data::PatchGeometry g = robotcar->geometry(static_cast<std::size_t>(s.index), 0);
        const double cell_px = 1.0 / hc.map_subpixels;
        const geo::Affine2 world_from_cell = robotcar->map().geoTransform().world_from_pixel() *
                                             g.patch_from_map.inverse() * geo::Affine2::scaling(cell_px, cell_px);
        const torch::Tensor prob = torch::softmax(lg.flatten(1).to(torch::kDouble), 1).to(torch::kFloat).contiguous();
        const std::string tif =
            "heatmap_" + split_slug + "_" + p.first + "_" + std::to_string(count[p.first] + 1) + ".tif";
        fs::create_directories(geotiff_dir);
        const int side = L * hc.map_subpixels;
        geo::writeFloatGeoTiff(geotiff_dir / tif, side, side, prob.data_ptr<float>(),
                               geo::GeoTransform(world_from_cell), robotcar->map().crs(),
                               "probability of the camera position (cvml-eval heat map)", false, "eval");
        geotiff_list.push_back(tif);
      }
    }
    if (nets.cvr) {
      hc.cvr_x = std::clamp(s.cx, 0.0, static_cast<double>(L));
      hc.cvr_y = std::clamp(s.cy, 0.0, static_cast<double>(L));
    }
    char title[512];
    std::snprintf(title, sizeof title, "%s case of %s: %s — error %.2f m (ours) / %.2f m (centre-only), prob@GT %.3g",
                  p.first.c_str(), split_slug.c_str(), s.name.c_str(), errors[p.second],
                  std::hypot(L / 2.0 - s.tx, L / 2.0 - s.ty) * s.mpp, s.prob);
    hc.title = title;
    const std::string file = "heatmap_" + split_slug + "_" + p.first + "_" + std::to_string(++count[p.first]) + ".png";
    if (o.figures) {
      figures::heatmapFigure(fig_dir / file, hc);
      figure_list.push_back(file);
    }
  }
}

}  // namespace

EvalSummary runEvaluation(const EvalOptions& o) {
  o.check();
  const torch::Device device = o.device == "cuda" ? torch::kCUDA : torch::kCPU;
  if (o.device == "cuda" && !torch::cuda::is_available())
    throw Error("eval", "--device cuda, but this LibTorch has no usable CUDA");
  if (o.figures && !figures::gnuplotAvailable())
    throw Error("eval", "gnuplot is not installed (apt-get install gnuplot-nox), or use --no-figures");
  if (o.threads > 0) at::set_num_threads(o.threads);
  RunModel first(o.run, o.weights, device);
  std::unique_ptr<RunModel> second;
  if (!o.cvr_run.empty()) {
    second = std::make_unique<RunModel>(o.cvr_run, "best", device);
    if (!second->cvr) throw Error("eval", o.cvr_run.string() + ": --cvr needs a CVR run (model.arch = \"cvr\")");
    if (first.cvr) throw Error("eval", "the evaluated run is itself CVR; --cvr adds a CVR baseline to a heat-map run");
    checkSameInputs(first.config, second->config, o.cvr_run);
  }
  Nets nets;
  nets.ours = first.cvr ? nullptr : &first;
  nets.cvr = first.cvr ? &first : second.get();
  const TrainConfig& c = nets.data();
  const int L = c.model.satellite_size;
  const int k = nets.ours ? nets.ours->subpixels() : 1, L_map = L * k;  // the heat map's cells per px, side
  const bool vigor = c.data.dataset == "vigor";
  if (!vigor && (o.semi_positives || !o.heading_noise.empty()))
    throw Error("eval", "--semi-positives and --heading-noise are VIGOR tests (this run is RobotCar)");
  if (o.orientation && !nets.ours) throw Error("eval", "the orientation test needs a heat-map run (this one is CVR)");
  if (o.temperature > 0 && !nets.ours)
    throw Error("eval", "--temperature scales heat maps; this run is CVR (its Gaussian's sigma is its validation RMS)");
  if (o.geotiff && vigor)
    throw Error("eval", "--geotiff needs samples cut from a georeferenced mosaic (RobotCar runs)");
  // Every split must open as the run's dataset before any work (a VIGOR split file given to a
  // RobotCar run, or the reverse, fails here with the file named).
  for (const auto& s : o.splits) {
    try {
      (void)makeDataset(c, {s, false});
    } catch (const Error& e) {
      throw Error("eval", s + ": not a split of this run's dataset (" + c.data.dataset + "): " + e.what());
    }
  }
  if (!first.cvr) calibrate(first, o);

  AtomicDirectory out(o.output, o.overwrite, "eval", "report.md");
  const fs::path fig_dir = out.tempPath() / "figures";
  fs::create_directories(fig_dir);
  Table table;
  std::vector<std::string> figure_list;
  std::string per_sample =
      "split,index,name,true_x,true_y,mpp,ours_x,ours_y,ours_error_m,ours_prob_gt,ours_peak,"
      "cvr_x,cvr_y,cvr_error_m,cvr_prob_gt,centre_error_m,centre_prob_gt\n";
  std::vector<std::string> labels, geotiffs;
  std::map<std::string, std::vector<std::string>> split_figures;
  std::vector<double> pooled_main, pooled_centre;
  const std::string main_method = nets.ours ? "ours" : "cvr";

  for (const std::string& split : o.splits) {
    const std::string label = splitLabel(split, c), sl = slug(label);
    labels.push_back(label);
    auto& figs = split_figures[label];
    // Positives / the test grid: the main subset.
    const std::vector<Sample> s = localize(nets, o, {split, false}, "positives", label);
    const auto ms = methodErrors(s, L, k, nets.ours != nullptr, nets.cvr);
    addLocalization(table, label, "positives", ms, L_map, s);
    if (nets.ours) table.add(label, "positives", "ours", "temperature", nets.ours->temperature);
    for (std::size_t i = 0; i < s.size(); ++i) {
      const Sample& r = s[i];
      per_sample += csvField(label) + "," + std::to_string(r.index) + "," + csvField(r.name) + "," + num(r.tx) + "," +
                    num(r.ty) + "," + num(r.mpp) + "," + num(r.ox) + "," + num(r.oy);
      std::size_t m = 0;
      per_sample += "," + (nets.ours ? num(ms[m].error_m[i]) + "," + num(ms[m].prob[i]) + "," + num(r.peak) : ",,");
      if (nets.ours) ++m;
      per_sample +=
          "," + num(r.cx) + "," + num(r.cy) + "," + (nets.cvr ? num(ms[m].error_m[i]) + "," + num(ms[m].prob[i]) : ",");
      if (nets.cvr) ++m;
      per_sample += "," + num(ms[m].error_m[i]) + "," + num(ms[m].prob[i]) + "\n";
    }
    pooled_main.insert(pooled_main.end(), ms.front().error_m.begin(), ms.front().error_m.end());
    pooled_centre.insert(pooled_centre.end(), ms.back().error_m.begin(), ms.back().error_m.end());
    if (o.figures) {
      std::vector<figures::Series> series;
      for (const auto& m : ms) series.push_back({methodTitle(m.method), m.error_m});
      figures::errorFigure(fig_dir / ("errors_" + sl + ".png"),
                           "localization errors, " + label + " (" + std::to_string(s.size()) + " samples)", series);
      figs.push_back("errors_" + sl + ".png");
      if (nets.ours) {
        std::vector<double> means, medians;
        std::vector<double> peak;
        for (const auto& r : s) peak.push_back(r.peak);
        for (const auto& pt : rankingCurve(ms.front().error_m, peak, kRankPercents)) {
          means.push_back(pt.errors.mean);
          medians.push_back(pt.errors.median);
        }
        figures::rankingFigure(fig_dir / ("ranking_" + sl + ".png"),
                               "error of the most confident predictions, " + label, kRankPercents, means, medians,
                               summarize(ms.front().error_m).median);
        figs.push_back("ranking_" + sl + ".png");
      }
    }
    if (o.figures || o.geotiff)
      heatmapCases(nets, o, split, s, ms.front().error_m, fig_dir, out.tempPath() / "geotiff", sl, figs, geotiffs);
    if (o.semi_positives) {
      DatasetRequest r{split, false};
      r.all_pairs = true;
      const auto sa = localize(nets, o, r, "positives + semi-positives", label);
      addLocalization(table, label, "all", methodErrors(sa, L, k, nets.ours != nullptr, nets.cvr), L_map, sa);
    }
    std::vector<figures::Series> noise_series;
    for (double x : o.heading_noise) {
      DatasetRequest r{split, false};
      r.heading_noise_deg = x;
      const auto sn = localize(nets, o, r, "heading noise " + num(x), label);
      const auto mn = methodErrors(sn, L, k, nets.ours != nullptr, nets.cvr);
      addLocalization(table, label, "noise" + num(x), mn, L_map, sn);
      if (noise_series.empty())
        for (const auto& m : mn) noise_series.push_back({methodTitle(m.method), {}});
      for (std::size_t i = 0; i < mn.size(); ++i) noise_series[i].values.push_back(summarize(mn[i].error_m).median);
    }
    if (o.figures && !o.heading_noise.empty()) {
      figures::noiseFigure(fig_dir / ("noise_" + sl + ".png"), "robustness to heading noise, " + label, o.heading_noise,
                           noise_series);
      figs.push_back("noise_" + sl + ".png");
    }
    if (o.orientation) {
      const Orientation r = orientationTest(first, o, split, label);
      std::size_t correct = 0;
      for (std::size_t i = 0; i < r.predicted.size(); ++i) correct += r.predicted[i] == r.truth[i];
      const double n = static_cast<double>(r.predicted.size());
      table.add(label, "orientation", "ours", "samples", n);
      table.add(label, "orientation", "ours", "accuracy", n > 0 ? correct / n : std::nan(""));
      const Summary ae = summarize(r.angle_error_deg), je = summarize(r.joint_error_m);
      table.add(label, "orientation", "ours", "mean_error_deg", ae.mean);
      table.add(label, "orientation", "ours", "median_error_deg", ae.median);
      table.add(label, "orientation", "ours", "joint_mean_m", je.mean);
      table.add(label, "orientation", "ours", "joint_median_m", je.median);
      const auto h = histogram(r.angle_error_deg, -11.25, 191.25, 9);
      for (std::size_t i = 0; i < h.size(); ++i)
        table.add(label, "orientation", "ours", "error_" + num(i * 22.5) + "deg", static_cast<double>(h[i]));
      if (o.figures) {
        figures::orientationFigure(fig_dir / ("orientation_" + sl + ".png"),
                                   "orientation errors, " + label + " (16 classes)", h);
        figs.push_back("orientation_" + sl + ".png");
      }
    }
  }
  // Across splits (RobotCar's per-traversal Table 2): the mean and std of each split's mean / median.
  if (o.splits.size() > 1) {
    for (const std::string method : {"ours", "cvr", "centre"}) {
      for (const std::string metric : {"mean_m", "median_m", "mean_prob_gt"}) {
        std::vector<double> v;
        for (const auto& l : labels) {
          const std::string x = table.get(l, "positives", method, metric);
          double d = 0;
          if (tryParseDouble(x, d)) v.push_back(d);
        }
        if (v.size() != labels.size()) continue;
        const Summary sm = summarize(v);
        table.add("splits", "positives", method, metric + "_mean", sm.mean);
        table.add("splits", "positives", method, metric + "_std", sm.std);
      }
    }
  }

  // metrics.csv
  std::string csv = "split,subset,method,metric,value\n";
  for (const auto& r : table.rows)
    csv += csvField(r.split) + "," + r.subset + "," + r.method + "," + r.metric + "," + r.value + "\n";
  writeFileAtomic(out.tempPath() / "metrics.csv", csv, false, "eval");
  writeFileAtomic(out.tempPath() / "per_sample.csv", per_sample, false, "eval");

  // report.md: every number below is a metrics.csv value, as written there.
  std::vector<std::string> methods;
  if (nets.ours) methods.push_back("ours");
  if (nets.cvr) methods.push_back("cvr");
  methods.push_back("centre");
  std::string md = "# cvml-eval report\n\n";
  md += "- run: `" + fs::absolute(o.run).string() + "` (" + (first.cvr ? "CVR" : "the paper's network") +
        ", weights `" + first.weights_file.filename().string() + "`)\n";
  if (second)
    md += "- CVR baseline: `" + fs::absolute(o.cvr_run).string() + "` (Gaussian sigma " + num(second->sigma_px) +
          " px)\n";
  if (first.cvr) md += "- CVR's Gaussian sigma: " + num(first.sigma_px) + " px (its validation errors)\n";
  if (!first.cvr)
    md += "- ours' heat maps: softmax(logits / T), T = " + num(first.temperature) + " (" + first.temperature_source +
          "; T moves no argmax, so no error)\n";
  md += "- dataset: " + c.data.dataset + ", satellite " + std::to_string(L) + " px, ground " +
        std::to_string(c.data.ground_width) + " x " + std::to_string(c.data.ground_height) + " px\n";
  if (k > 1)
    md += "- heat map: " + std::to_string(L_map) + " x " + std::to_string(L_map) + " cells of 1/" + std::to_string(k) +
          " px (model.output_subpixels = " + std::to_string(k) +
          "); every prob@GT below, CVR's and centre-only's too, is that of one such cell\n";
  md +=
      "- errors: metres between the true camera position and the prediction (our heat map's most probable cell); "
      "prob@GT: the probability of the cell holding the camera; centre-only predicts the patch centre (its Gaussian's "
      "sigma fitted on the evaluated samples themselves); uniform = 1/(cells per side)^2; within r m: the share of "
      "samples whose error is at most r metres\n\n";
  const auto locTable = [&](const std::string& label, const std::string& subset, const std::string& heading) {
    md += "### " + heading + " (" + table.get(label, subset, methods.front(), "samples") + " samples)\n\n";
    md += "| method | mean error (m) | median error (m) | mean prob@GT | median prob@GT |";
    std::string rule = "\n|---|---|---|---|---|", blank;  // the header's rule; the uniform row's empty cells
    for (double r : kWithinMetres) {
      md += " within " + num(r) + " m |";
      rule += "---|";
      blank += " |";
    }
    md += rule + "\n";
    for (const auto& m : methods) {
      md += "| " + methodTitle(m) + " | " + table.get(label, subset, m, "mean_m") + " | " +
            table.get(label, subset, m, "median_m") + " | " + table.get(label, subset, m, "mean_prob_gt") + " | " +
            table.get(label, subset, m, "median_prob_gt") + " |";
      for (double r : kWithinMetres) md += " " + table.get(label, subset, m, withinMetric(r)) + " |";
      md += "\n";
    }
    if (nets.ours)
      md += "| ours, raw maps (T = 1) | | | " + table.get(label, subset, "ours", "mean_prob_gt_raw") + " | " +
            table.get(label, subset, "ours", "median_prob_gt_raw") + " |" + blank + "\n";
    md += "| uniform | | | " + table.get(label, subset, "uniform", "prob_gt") + " | " +
          table.get(label, subset, "uniform", "prob_gt") + " |" + blank + "\n\n";
    for (const auto& m : methods)
      if (m != "centre")
        md += "- " + methodTitle(m) + " is closer than centre-only on " +
              table.get(label, subset, m, "wins_vs_centre") + " of " + table.get(label, subset, m, "pairs_vs_centre") +
              " samples (ties dropped); one-sided sign test p = " + table.get(label, subset, m, "sign_test_p") + "\n";
    md += "\n";
  };
  for (const auto& label : labels) {
    md += "## " + label + "\n\n";
    locTable(label, "positives", vigor ? "Positives" : "Test grid");
    if (nets.ours) {
      md +=
          "### Confidence ranking (ours: the x % of samples with the highest peak probability)\n\n| top x % | mean "
          "error (m) | median error (m) |\n|---|---|---|\n";
      for (double p : kRankPercents)
        md += "| " + num(p) + " | " + table.get(label, "positives", "ours", "top" + num(p) + "_mean_m") + " | " +
              table.get(label, "positives", "ours", "top" + num(p) + "_median_m") + " |\n";
      md += "\n";
    }
    if (o.semi_positives) locTable(label, "all", "Positives + semi-positives");
    if (!o.heading_noise.empty()) {
      md += "### Heading noise (panorama shifted by U(-x, x) deg): median error (m)\n\n| noise (deg) |";
      for (const auto& m : methods) md += " " + methodTitle(m) + " |";
      md += "\n|---|";
      for (std::size_t i = 0; i < methods.size(); ++i) md += "---|";
      md += "\n";
      for (double x : o.heading_noise) {
        md += "| ±" + num(x) + " |";
        for (const auto& m : methods) md += " " + table.get(label, "noise" + num(x), m, "median_m") + " |";
        md += "\n";
      }
      md += "\n";
    }
    if (o.orientation) {
      md += "### Orientation (16 classes of 22.5 deg, one softmax over the 16 maps)\n\n";
      md +=
          "| samples | accuracy | mean error (deg) | median error (deg) | joint mean error (m) | joint median error "
          "(m) |\n"
          "|---|---|---|---|---|---|\n| " +
          table.get(label, "orientation", "ours", "samples") + " | " +
          table.get(label, "orientation", "ours", "accuracy") + " | " +
          table.get(label, "orientation", "ours", "mean_error_deg") + " | " +
          table.get(label, "orientation", "ours", "median_error_deg") + " | " +
          table.get(label, "orientation", "ours", "joint_mean_m") + " | " +
          table.get(label, "orientation", "ours", "joint_median_m") + " |\n\n";
    }
    for (const auto& f : split_figures[label]) md += "![" + f + "](figures/" + f + ")\n\n";
  }
  if (o.splits.size() > 1) {
    md += "## Across the " + std::to_string(o.splits.size()) + " splits (mean ± std of the per-split values)\n\n";
    md += "| method | mean error (m) | median error (m) | mean prob@GT |\n|---|---|---|---|\n";
    for (const auto& m : methods) {
      md += "| " + methodTitle(m) + " |";
      for (const std::string metric : {"mean_m", "median_m", "mean_prob_gt"})
        md += " " + table.get("splits", "positives", m, metric + "_mean") + " ± " +
              table.get("splits", "positives", m, metric + "_std") + " |";
      md += "\n";
    }
    md += "\n";
  }
  if (!geotiffs.empty()) {
    md +=
        "## Heat maps as GeoTIFFs\n\nOn each patch's georeference in the mosaic's CRS (float32 probabilities; open "
        "them in QGIS over the mosaic):\n\n";
    for (const auto& g : geotiffs) md += "- [geotiff/" + g + "](geotiff/" + g + ")\n";
    md += "\n";
  }
  writeFileAtomic(out.tempPath() / "report.md", md, false, "eval");
  out.commit();

  EvalSummary r;
  r.samples = pooled_main.size();
  r.mean_m = summarize(pooled_main).mean;
  r.median_m = summarize(pooled_main).median;
  r.centre_median_m = summarize(pooled_centre).median;
  r.sign_test_p = signTest(pooled_main, pooled_centre).p_value;
  return r;
}

}  // namespace cvml::train
