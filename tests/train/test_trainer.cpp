// cvml-train end to end on a cvml-synth VIGOR tree: the loss falls, a killed run resumes bit for
// bit, bad input is one line before any training; weights in (torchvision VGG16) and out (checked
// against an independent PyTorch implementation of the network).
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <iterator>
#include <thread>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/train/config.hpp"
#include "cvml/train/data.hpp"
#include "cvml/train/model.hpp"
#include "cvml/train/weights.hpp"
#include "test_support.hpp"
#include "torch_catch.hpp"

namespace fs = std::filesystem;
using namespace cvml;
using namespace cvml::train;

namespace {

std::string quote(const fs::path& p) {
  return "'" + p.string() + "'";
}

// A CPU-sized run on the synthetic New York panoramas (24 lines, all used for training; the 12
// same-area test lines for validation).
// `extra` goes into [train], `model_extra` into [model].
void writeConfig(const fs::path& path, int epochs, const std::string& extra = "", const std::string& model_extra = "") {
  const fs::path v = test::synthSmall() / "vigor";
  std::ofstream(path) << "[data]\n"
                      << "dataset = \"vigor\"\nroot = \"" << v.string() << "\"\n"
                      << "train = \"" << (v / "splits/NewYork/pano_label_balanced__corrected.txt").string() << "\"\n"
                      << "val = \"" << (v / "splits/NewYork/same_area_balanced_test__corrected.txt").string() << "\"\n"
                      << "city = \"NewYork\"\nground_width = 128\nground_height = 64\nworkers = 1\n"
                      << "[model]\nsatellite_size = 128\ncells = 4\nwidth = 0.0625\ndecoder_floor = 8\n"
                      << model_extra << "[train]\nepochs = " << epochs
                      << "\nbatch_size = 4\nlr = 1e-4\nseed = 7\nthreads = 1\n"
                      << extra;
}

std::string trainCmd(const std::string& args) {
  return (test::toolsDir() / "cvml-train").string() + " --quiet " + args;
}

// Runs cvml-train with `args` and requires success (its stderr shown when it fails).
void trainOk(const std::string& args) {
  const auto r = test::runCommand(trainCmd(args));
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
}

std::vector<double> column(const fs::path& csv, const std::string& name) {
  const auto lines = readLines(csv, "test");
  const auto header = cvml::parseCsvRecord(lines.at(0), "test", "csv");
  const auto col = static_cast<std::size_t>(std::find(header.begin(), header.end(), name) - header.begin());
  std::vector<double> out;
  for (std::size_t i = 1; i < lines.size(); ++i)
    out.push_back(std::stod(cvml::parseCsvRecord(lines[i], "test", "csv").at(col)));
  return out;
}

// Trains `config` to the end into full/, and again into killed/ killed by SIGKILL once step 3 is
// done (a checkpoint exists at step 2; steps 3.. are lost and redone), then resumes killed/:
// both must end with the same weights and the same per-step losses.
void killResumeAndCompare(const std::string& config) {
  REQUIRE(test::runCommand(trainCmd("--config " + config + " -o full")).exit_code == 0);
  const pid_t pid = fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    execl("/bin/sh", "sh", "-c", ("exec " + trainCmd("--config " + config + " -o killed") + " 2>/dev/null").c_str(),
          nullptr);
    _exit(127);
  }
  bool killed = false;
  for (int i = 0; i < 6000 && !killed; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    if (fs::is_regular_file("killed/metrics_steps.csv") && readLines("killed/metrics_steps.csv", "t").size() >= 4 &&
        fs::is_regular_file("killed/checkpoint.pt")) {
      kill(pid, SIGKILL);
      killed = true;
    }
  }
  int status = 0;
  waitpid(pid, &status, 0);
  REQUIRE(killed);
  REQUIRE(WIFSIGNALED(status));
  CHECK_FALSE(fs::exists("killed/last_weights.pt"));
  // A kill can also tear the line being appended: resuming drops it with the rows past the checkpoint.
  std::ofstream("killed/metrics_steps.csv", std::ios::app) << "1,99,0,0.5";
  trainOk("-o killed --resume");
  const auto a = readStateDict("full/last_weights.pt"), b = readStateDict("killed/last_weights.pt");
  REQUIRE(a.size() == b.size());
  for (const auto& kv : a) {
    INFO(kv.key());
    CHECK(torch::equal(kv.value(), b.at(kv.key())));
  }
  CHECK(column("full/metrics_steps.csv", "loss") == column("killed/metrics_steps.csv", "loss"));
  CHECK(column("full/metrics_epochs.csv", "train_loss") == column("killed/metrics_epochs.csv", "train_loss"));
}

}  // namespace

TEST_CASE("cvml-train: a few epochs on the synthetic VIGOR tree lower the loss, with metrics and weights") {
  writeConfig("run.toml", 6);
  trainOk("--config run.toml -o run");
  for (const char* f : {"config.toml", "log.txt", "metrics_steps.csv", "metrics_epochs.csv", "checkpoint.pt",
                        "best_weights.pt", "last_weights.pt"})
    CHECK(fs::is_regular_file(fs::path("run") / f));
  const auto loss = column("run/metrics_steps.csv", "loss");
  REQUIRE(loss.size() == 36);  // 6 epochs x 24 / 4
  const double first = (loss[0] + loss[1] + loss[2] + loss[3] + loss[4] + loss[5]) / 6;
  const double last = (loss[30] + loss[31] + loss[32] + loss[33] + loss[34] + loss[35]) / 6;
  CHECK(last < 0.9 * first);
  const auto val = column("run/metrics_epochs.csv", "val_mean_m");
  CHECK(val.size() == 6);
  for (double v : val) CHECK(std::isfinite(v));
  // The heat maps' maximum-likelihood temperature on each epoch's validation (metrics.hpp).
  for (double t : column("run/metrics_epochs.csv", "val_temperature")) CHECK((t > 0 && t <= 4));
  // The resolved config reads back as the same configuration.
  const TrainConfig a = TrainConfig::load("run.toml", {}), b = TrainConfig::load("run/config.toml", {});
  CHECK(a.toToml() == b.toToml());
  // A non-default key reaches the model and is written back.
  const TrainConfig unpooled = TrainConfig::load("run.toml", {"model.ground_pool=false"});
  CHECK(a.model.ground_pool);
  CHECK_FALSE(modelOptions(unpooled).ground_pool);
  CHECK_THAT(unpooled.toToml(), Catch::Contains("ground_pool = false"));
  CHECK(modelOptions(a).satellite_stride == 16);
  const TrainConfig atrous = TrainConfig::load("run.toml", {"model.satellite_stride=8"});
  CHECK(modelOptions(atrous).satellite_stride == 8);
  CHECK_THAT(atrous.toToml(), Catch::Contains("satellite_stride = 8"));
  CHECK(modelOptions(a).decoder_norm == Norm::kNone);
  const TrainConfig normed = TrainConfig::load("run.toml", {"model.decoder_norm=batch"});
  CHECK(modelOptions(normed).decoder_norm == Norm::kBatch);
  CHECK_THAT(normed.toToml(), Catch::Contains("decoder_norm = 'batch'"));
  CHECK(modelOptions(a).encoder_norm == Norm::kNone);
  const TrainConfig enc = TrainConfig::load("run.toml", {"model.encoder_norm=batch"});
  CHECK(modelOptions(enc).encoder_norm == Norm::kBatch);
  CHECK_THAT(enc.toToml(), Catch::Contains("encoder_norm = 'batch'"));
  CHECK_FALSE(modelOptions(a).ground_every_stage);
  const TrainConfig staged = TrainConfig::load("run.toml", {"model.ground_every_stage=true", "model.fusion=S+M+G"});
  CHECK(modelOptions(staged).ground_every_stage);
  CHECK_THAT(staged.toToml(), Catch::Contains("ground_every_stage = true"));
  CHECK_FALSE(modelOptions(a).matching_every_stage);
  const TrainConfig matched = TrainConfig::load("run.toml", {"model.matching_every_stage=true"});
  CHECK(modelOptions(matched).matching_every_stage);
  CHECK_THAT(matched.toToml(), Catch::Contains("matching_every_stage = true"));
  CHECK(modelOptions(a).matching_gain == 1);
  const TrainConfig gained = TrainConfig::load("run.toml", {"model.matching_gain=10"});
  CHECK(modelOptions(gained).matching_gain == 10);
  CHECK_THAT(gained.toToml(), Catch::Contains("matching_gain = 10.0"));
  CHECK(a.train.orientation_negatives == 0);
  const TrainConfig turned = TrainConfig::load("run.toml", {"train.orientation_negatives=2"});
  CHECK(turned.train.orientation_negatives == 2);
  CHECK_THAT(turned.toToml(), Catch::Contains("orientation_negatives = 2"));
  CHECK(turned.train.orientation_right_angle_share == 0.2);
  const TrainConfig square =
      TrainConfig::load("run.toml", {"train.orientation_negatives=1", "train.orientation_right_angle_share=0.6"});
  CHECK(square.train.orientation_right_angle_share == 0.6);
  CHECK_THAT(square.toToml(), Catch::Contains("orientation_right_angle_share = "));
  fs::create_directories("square");
  std::ofstream("square/config.toml") << square.toToml();  // what a run folder holds reads back
  const TrainConfig again = TrainConfig::load("square/config.toml", {});
  CHECK(again.train.orientation_right_angle_share == 0.6);
  CHECK(again.toToml() == square.toToml());
  CHECK(square.train.orientation_negatives_fraction == 1);
  const TrainConfig part =
      TrainConfig::load("run.toml", {"train.orientation_negatives=1", "train.orientation_negatives_fraction=0.25"});
  CHECK(part.train.orientation_negatives_fraction == 0.25);
  CHECK_THAT(part.toToml(), Catch::Contains("orientation_negatives_fraction = 0.25"));
  // round(f B), at least one sample, at most the batch.
  CHECK(turnedSamples(1, 8) == 8);
  CHECK(turnedSamples(0.25, 8) == 2);
  CHECK(turnedSamples(0.3, 8) == 2);
  CHECK(turnedSamples(0.5, 3) == 2);
  CHECK(turnedSamples(0.01, 8) == 1);
  CHECK(turnedSamples(0.25, 1) == 1);
  CHECK_THROWS_WITH(turnedSamples(0, 8), Catch::Contains("within (0, 1]"));
}

TEST_CASE("cvml-train: orientation negatives add turned panoramas to the heat-map loss's softmax") {
  // One step from the same weights and batch: with K = 2 turned copies in the softmax the aligned
  // map keeps less of the mass, so L_out is strictly larger; the run says what it trains with.
  writeConfig("neg.toml", 1, "steps_per_epoch = 1\nval_batches = 1\n");
  trainOk("--config neg.toml -o neg0");
  trainOk("--config neg.toml --set train.orientation_negatives=2 -o neg2");
  const auto out0 = column("neg0/metrics_steps.csv", "loss_out"), out2 = column("neg2/metrics_steps.csv", "loss_out");
  REQUIRE(out0.size() == 1);
  REQUIRE(out2.size() == 1);
  CHECK(std::isfinite(out2[0]));
  CHECK(out2[0] > out0[0]);
  CHECK(column("neg2/metrics_steps.csv", "loss_sim")[0] > column("neg0/metrics_steps.csv", "loss_sim")[0]);
  std::ifstream log("neg2/log.txt");
  const std::string text((std::istreambuf_iterator<char>(log)), std::istreambuf_iterator<char>());
  CHECK_THAT(text, Catch::Contains("2 turned copies of each panorama as negatives (right-angle share 0.2)"));
  // Negatives for half the batch: L_out strictly between the two (the turned samples' share of the
  // mean rises, the others' stays the paper's), and the log says so.
  trainOk(
      "--config neg.toml --set train.orientation_negatives=2 --set train.orientation_negatives_fraction=0.5 -o "
      "neg2half");
  const auto half = column("neg2half/metrics_steps.csv", "loss_out");
  REQUIRE(half.size() == 1);
  CHECK(half[0] > out0[0]);
  CHECK(half[0] < out2[0]);
  std::ifstream half_log("neg2half/log.txt");
  const std::string half_text((std::istreambuf_iterator<char>(half_log)), std::istreambuf_iterator<char>());
  CHECK_THAT(half_text,
             Catch::Contains("2 turned copies of 2 of each batch's 4 panoramas as negatives (right-angle share 0.2)"));
}

TEST_CASE("learning-rate schedules: constant, and cosine from lr to lr * lr_final over the horizon") {
  TrainConfig::Optim o;
  o.lr = 2e-4;
  for (std::int64_t s : {0, 1, 50, 1000, 100000}) CHECK(scheduledLr(o, s, 100) == 2e-4);
  o.lr_schedule = "cosine";
  o.lr_final = 0.05;
  CHECK(scheduledLr(o, 0, 100) == Approx(2e-4).epsilon(1e-14));
  CHECK(scheduledLr(o, 50, 100) == Approx(2e-4 * (1 + 0.05) / 2).epsilon(1e-14));
  CHECK(scheduledLr(o, 25, 100) == Approx(2e-4 * (0.05 + 0.95 * (1 + std::sqrt(0.5)) / 2)).epsilon(1e-14));
  CHECK(scheduledLr(o, 100, 100) == Approx(2e-4 * 0.05).epsilon(1e-14));
  CHECK(scheduledLr(o, 5000, 100) == scheduledLr(o, 100, 100));  // held after the horizon
  for (std::int64_t s = 1; s <= 100; ++s) CHECK(scheduledLr(o, s, 100) < scheduledLr(o, s - 1, 100));
  // Symmetric about the half-way point: lr(s) + lr(H - s) = lr * (1 + f).
  CHECK(scheduledLr(o, 10, 100) + scheduledLr(o, 90, 100) == Approx(2e-4 * 1.05).epsilon(1e-14));
  CHECK_THROWS_WITH(scheduledLr(o, 0, 0), Catch::Contains("horizon of at least one step"));
  // scheduledLr is scheduledLrAt at step / horizon.
  for (std::int64_t s : {0, 7, 50, 99, 100, 250})
    CHECK(scheduledLr(o, s, 100) == scheduledLrAt(o, static_cast<double>(std::min<std::int64_t>(s, 100)) / 100.0));
}

TEST_CASE("target sigma schedule: constant, or the rate's cosine from sigma0 down to target_sigma_final_px") {
  TrainConfig::Optim o;
  for (double t : {0.0, 0.5, 1.0}) CHECK(scheduledTargetSigmaAt(o, t, 1.0) == 1.0);  // final 0: constant
  o.lr_schedule = "cosine";
  o.lr_final = 0.01;
  o.lr_decay_start = 0.8;
  CHECK(scheduledTargetSigmaAt(o, 0.9, 1.0) == 1.0);
  o.target_sigma_final_px = 0.5;
  // sigma0 up to the decay's start, their mean half way through it, the final sigma from the
  // horizon on; the same cosine as the rate: (sigma - s1) / (sigma0 - s1) = (lr / lr0 - f) / (1 - f).
  for (double t : {-1.0, 0.0, 0.5, 0.8}) CHECK(scheduledTargetSigmaAt(o, t, 1.0) == 1.0);
  CHECK(scheduledTargetSigmaAt(o, 0.9, 1.0) == Approx(0.75).epsilon(1e-14));
  CHECK(scheduledTargetSigmaAt(o, 1.0, 1.0) == Approx(0.5).epsilon(1e-14));
  CHECK(scheduledTargetSigmaAt(o, 7.0, 1.0) == Approx(0.5).epsilon(1e-14));
  for (double t : {0.82, 0.85, 0.93, 0.99}) {
    const double lr_share = (scheduledLrAt(o, t) / o.lr - o.lr_final) / (1 - o.lr_final);
    CHECK((scheduledTargetSigmaAt(o, t, 2.0) - 0.5) / 1.5 == Approx(lr_share).epsilon(1e-12));
  }
  CHECK_THROWS_WITH(scheduledTargetSigmaAt(o, std::nan(""), 1.0), Catch::Contains("NaN"));
  o.lr_schedule = "constant";
  CHECK_THROWS_WITH(scheduledTargetSigmaAt(o, 0.5, 1.0), Catch::Contains("cosine"));
}

TEST_CASE("beta schedule: constant, or geometric with the rate's cosine from beta down to beta_final") {
  TrainConfig::Optim o;
  for (double t : {0.0, 0.5, 1.0}) CHECK(scheduledBetaAt(o, t) == 1e4);  // final 0: the paper's beta
  o.lr_schedule = "cosine";
  o.lr_final = 0.01;
  o.lr_decay_start = 0.8;
  CHECK(scheduledBetaAt(o, 0.95) == 1e4);
  o.beta_final = 1e2;
  // beta up to the decay's start, the geometric mean half way through it, beta_final from the
  // horizon on; log(beta) follows the rate's cosine: log(beta / b1) / log(b0 / b1) = (lr / lr0 - f) / (1 - f).
  for (double t : {-1.0, 0.0, 0.5, 0.8}) CHECK(scheduledBetaAt(o, t) == Approx(1e4).epsilon(1e-14));
  CHECK(scheduledBetaAt(o, 0.9) == Approx(1e3).epsilon(1e-12));
  CHECK(scheduledBetaAt(o, 1.0) == Approx(1e2).epsilon(1e-12));
  CHECK(scheduledBetaAt(o, 3.0) == Approx(1e2).epsilon(1e-12));
  for (double t : {0.82, 0.85, 0.93, 0.99}) {
    const double lr_share = (scheduledLrAt(o, t) / o.lr - o.lr_final) / (1 - o.lr_final);
    CHECK(std::log(scheduledBetaAt(o, t) / 1e2) / std::log(1e2) == Approx(lr_share).epsilon(1e-12));
  }
  CHECK_THROWS_WITH(scheduledBetaAt(o, std::nan("")), Catch::Contains("NaN"));
  o.lr_schedule = "constant";
  CHECK_THROWS_WITH(scheduledBetaAt(o, 0.5), Catch::Contains("cosine"));
  // The config: within range, only with the cosine it follows, and written back.
  writeConfig("run.toml", 1);
  const TrainConfig lowered = TrainConfig::load("run.toml", {"train.beta_final=10", "train.lr_schedule=\"cosine\""});
  CHECK(lowered.train.beta_final == 10);
  CHECK_THAT(lowered.toToml(), Catch::Contains("beta_final = 10"));
  CHECK(TrainConfig::load("run.toml", {}).train.beta_final == 0);
  CHECK_THROWS_WITH(TrainConfig::load("run.toml", {"train.beta_final=10"}),
                    Catch::Contains("train.beta_final lowers beta with the rate's cosine: it needs train.lr_schedule"));
  CHECK_THROWS_WITH(TrainConfig::load("run.toml", {"train.beta_final=-1", "train.lr_schedule=\"cosine\""}),
                    Catch::Contains("train.beta_final must be >= 0"));
  CHECK_THROWS_WITH(
      TrainConfig::load("run.toml", {"train.beta_final=10", "train.beta=0", "train.lr_schedule=\"cosine\""}),
      Catch::Contains("train.beta_final needs train.beta > 0"));
}

TEST_CASE("learning-rate schedules: a cosine over the horizon's tail after lr_decay_start") {
  TrainConfig::Optim o;
  o.lr = 8e-4;
  o.lr_schedule = "cosine";
  o.lr_final = 0.01;
  o.lr_decay_start = 0.8;
  // Held at lr up to the start, then the cosine over the remaining fifth: half way at 0.9.
  for (double t : {-1.0, 0.0, 0.3, 0.79, 0.8}) CHECK(scheduledLrAt(o, t) == 8e-4);
  CHECK(scheduledLrAt(o, 0.9) == Approx(8e-4 * (1 + 0.01) / 2).epsilon(1e-13));
  CHECK(scheduledLrAt(o, 0.85) == Approx(8e-4 * (0.01 + 0.99 * (1 + std::sqrt(0.5)) / 2)).epsilon(1e-13));
  CHECK(scheduledLrAt(o, 1.0) == Approx(8e-6).epsilon(1e-13));
  CHECK(scheduledLrAt(o, 7.5) == scheduledLrAt(o, 1.0));  // held after the horizon
  for (int i = 1; i <= 200; ++i) {
    INFO(i);
    const double t = i / 200.0, prev = (i - 1) / 200.0;
    if (t <= 0.8)
      CHECK(scheduledLrAt(o, t) == 8e-4);
    else
      CHECK(scheduledLrAt(o, t) < scheduledLrAt(o, prev));
  }
  // In steps: a horizon of 1000 holds lr for 800 steps; step 900 is half way down.
  CHECK(scheduledLr(o, 800, 1000) == 8e-4);
  CHECK(scheduledLr(o, 801, 1000) < 8e-4);
  CHECK(scheduledLr(o, 900, 1000) == Approx(8e-4 * 1.01 / 2).epsilon(1e-13));
  // Start 0 is the plain cosine; a NaN progress is an error, not a NaN rate.
  TrainConfig::Optim plain = o;
  plain.lr_decay_start = 0;
  CHECK(scheduledLrAt(plain, 0.5) == Approx(8e-4 * 1.01 / 2).epsilon(1e-13));
  CHECK_THROWS_WITH(scheduledLrAt(o, std::nan("")), Catch::Contains("progress is NaN"));
  // The constant schedule ignores both.
  TrainConfig::Optim constant = o;
  constant.lr_schedule = "constant";
  CHECK(scheduledLrAt(constant, 0.95) == 8e-4);
}

TEST_CASE("cvml-train: schedule_clock = time measures the cosine against the time limit") {
  // Bounds that do not depend on the machine's speed. A limit of 1e6 s: a few steps are ~0 of the
  // way, so the rate stays lr (to ~1e-9) where the steps clock (horizon 4 steps, decay from step 2)
  // has fallen by step 3 to lr (1 + f) / 2. A limit of 1 microsecond: the first
  // step is past the horizon, so it takes lr * lr_final.
  writeConfig("run.toml", 1,
              "steps_per_epoch = 4\nval_batches = 1\nlr_schedule = \"cosine\"\nlr_final = 0.01\n"
              "lr_decay_start = 0.5\n");
  trainOk("--config run.toml -o by-steps");
  trainOk("--config run.toml --set train.schedule_clock=\"time\" --set train.time_limit_s=1e6 -o long");
  trainOk("--config run.toml --set train.schedule_clock=\"time\" --set train.time_limit_s=1e-6 -o short");
  const TrainConfig cfg = TrainConfig::load("run.toml", {});
  const double lr0 = cfg.train.lr;
  const auto steps = column("by-steps/metrics_steps.csv", "lr");
  REQUIRE(steps.size() == 4);
  for (std::size_t i = 0; i < 4; ++i) CHECK(steps[i] == scheduledLr(cfg.train, static_cast<std::int64_t>(i), 4));
  CHECK(steps[2] == lr0);                                          // the decay starts half way, at step 2
  CHECK(steps[3] == Approx(lr0 * (1 + 0.01) / 2).epsilon(1e-12));  // half way down at 3 / 4
  const auto long_lr = column("long/metrics_steps.csv", "lr");
  REQUIRE(long_lr.size() == 4);
  for (std::size_t i = 0; i < 4; ++i) {
    INFO(i);
    CHECK(long_lr[i] <= lr0);
    CHECK(long_lr[i] == Approx(lr0).epsilon(1e-9));
    if (i > 0) CHECK(long_lr[i] <= long_lr[i - 1]);
  }
  const auto short_lr = column("short/metrics_steps.csv", "lr");
  REQUIRE(short_lr.size() == 1);
  CHECK(short_lr[0] == Approx(0.01 * lr0).epsilon(1e-12));
  CHECK_THAT(
      readFile("long/log.txt", "test"),
      Catch::Contains(
          "Adam's rate 0.0001, a cosine down to 1e-06 over 500000 to 1e+06 s of this session's 1e+06 s time limit"));
  CHECK_THAT(readFile("by-steps/log.txt", "test"), Catch::Contains("over steps 2 to 4"));
  // The keys are written back to the run folder's config.
  const TrainConfig again = TrainConfig::load("long/config.toml", {});
  CHECK(again.train.schedule_clock == "time");
  CHECK(again.train.lr_decay_start == 0.5);
}

TEST_CASE("cvml-train: resuming a run whose metrics_epochs.csv predates a column brings the file up to date") {
  writeConfig("old.toml", 1);
  trainOk("--config old.toml -o old");
  // As cvml-train wrote it before val_temperature: the same rows without that column.
  const auto lines = readLines("old/metrics_epochs.csv", "test");
  REQUIRE(lines.size() == 2);
  const auto header = cvml::parseCsvRecord(lines[0], "test", "csv");
  const auto vt = static_cast<std::size_t>(std::find(header.begin(), header.end(), "val_temperature") - header.begin());
  REQUIRE(vt < header.size());
  std::string old;
  for (const auto& l : lines) {
    auto f = cvml::parseCsvRecord(l, "test", "csv");
    f.erase(f.begin() + static_cast<std::ptrdiff_t>(vt));
    std::string row;
    for (const auto& x : f) row += (row.empty() ? "" : ",") + x;
    old += row + "\n";
  }
  std::ofstream("old/metrics_epochs.csv", std::ios::trunc) << old;
  const double mean0 = column("old/metrics_epochs.csv", "val_mean_m").at(0);
  trainOk("-o old --resume --set train.epochs=2");
  CHECK(readLines("old/metrics_epochs.csv", "test").at(0) == lines[0]);  // today's header
  const auto t = column("old/metrics_epochs.csv", "val_temperature");
  REQUIRE(t.size() == 2);
  CHECK(std::isnan(t[0]));  // the older row: not recorded
  CHECK(t[1] > 0);
  CHECK(column("old/metrics_epochs.csv", "val_mean_m").at(0) == mean0);
}

TEST_CASE("cvml-train: a run killed mid-epoch and resumed ends bit-identical to an uninterrupted one") {
  // With a cosine schedule whose horizon (10 steps) ends before the run (12 steps): the resumed
  // run must follow the same rates, and the last two steps hold lr * lr_final.
  writeConfig("run.toml", 2, "checkpoint_every = 2\nlr_schedule = \"cosine\"\nlr_final = 0.1\nschedule_steps = 10\n");
  killResumeAndCompare("run.toml");
  const TrainConfig cfg = TrainConfig::load("run.toml", {});
  const auto lr = column("full/metrics_steps.csv", "lr");
  REQUIRE(lr.size() == 12);
  for (std::size_t i = 0; i < lr.size(); ++i) {
    INFO(i);
    CHECK(lr[i] == scheduledLr(cfg.train, static_cast<std::int64_t>(i), 10));
  }
  CHECK(lr[0] == Approx(1e-4).epsilon(1e-12));
  CHECK(lr[11] == Approx(1e-5).epsilon(1e-12));
  CHECK(column("killed/metrics_steps.csv", "lr") == lr);
}

TEST_CASE("cvml-train: a run with orientation negatives killed and resumed draws the same turns") {
  // The turns are keyed by (seed, step): the redone steps 3.. must turn the same panoramas by the
  // same angles, or the weights and the losses part.
  writeConfig("neg.toml", 2, "checkpoint_every = 2\norientation_negatives = 2\norientation_right_angle_share = 0.6\n");
  killResumeAndCompare("neg.toml");
  std::ifstream log("killed/log.txt");
  const std::string text((std::istreambuf_iterator<char>(log)), std::istreambuf_iterator<char>());
  CHECK_THAT(text, Catch::Contains("2 turned copies of each panorama as negatives (right-angle share 0.6)"));
}

TEST_CASE("cvml-train: a run with batch norms killed and resumed ends bit-identical, running statistics included") {
  // The BatchNorms' running means and variances are buffers: the checkpoint must carry them, and
  // last_weights.pt (compared tensor by tensor, buffers too) holds them.
  writeConfig("bn.toml", 2, "checkpoint_every = 2\n", "encoder_norm = \"batch\"\ndecoder_norm = \"batch\"\n");
  killResumeAndCompare("bn.toml");
  const auto w = readStateDict("full/last_weights.pt");
  REQUIRE(w.contains("vgg_sat.norm1_1.running_var"));
  REQUIRE(w.contains("stage0_norm1.running_mean"));
  CHECK(w.at("vgg_sat.norm1_1.num_batches_tracked").item<std::int64_t>() == 12);       // 2 epochs of 6 steps
  CHECK((w.at("vgg_sat.norm1_1.running_var") - 1).abs().max().item<float>() > 1e-3f);  // the statistics moved
}

TEST_CASE(
    "cvml-train: train.ema_decay validates and saves a weight average, trains as without, resumes bit-identically") {
  // Killed and resumed: the checkpoint carries the average (last_weights.pt is the average's and
  // must come out the same), with batch norms, whose running statistics are averaged too.
  writeConfig("ema.toml", 2, "checkpoint_every = 2\nema_decay = 0.8\n", "encoder_norm = \"batch\"\n");
  killResumeAndCompare("ema.toml");
  std::ifstream log("full/log.txt");
  const std::string text((std::istreambuf_iterator<char>(log)), std::istreambuf_iterator<char>());
  CHECK_THAT(text, Catch::Contains("an exponential moving average of the weights (decay 0.8, ~5 steps)"));
  // The same run without the average: every step's loss is the same (validation swapped the
  // average in and the raw weights back, bit for bit), the saved weights are not.
  writeConfig("plain.toml", 2, "checkpoint_every = 2\n", "encoder_norm = \"batch\"\n");
  trainOk("--config plain.toml -o plain");
  CHECK(column("plain/metrics_steps.csv", "loss") == column("full/metrics_steps.csv", "loss"));
  const auto raw = readStateDict("plain/last_weights.pt"), avg = readStateDict("full/last_weights.pt");
  REQUIRE(raw.size() == avg.size());
  double moved = 0;
  for (const auto& kv : raw) {
    INFO(kv.key());
    const torch::Tensor a = avg.at(kv.key());
    if (!torch::isFloatingType(a.scalar_type())) {
      CHECK(torch::equal(a, kv.value()));  // num_batches_tracked: copied, 12 in both
      continue;
    }
    REQUIRE(torch::isfinite(a).all().item<bool>());
    moved = std::max(moved, (a - kv.value()).abs().max().item<double>());
  }
  CHECK(moved > 1e-6);
  // Validation saw the average (12 steps leave every argmax where it was: the errors agree, the maps not).
  CHECK(column("plain/metrics_epochs.csv", "val_mean_prob_gt") !=
        column("full/metrics_epochs.csv", "val_mean_prob_gt"));
  // A decay near 0 is no average (d_n = 1e-9: each update takes the new weights): the saved weights
  // are then the raw ones.
  writeConfig("tiny.toml", 2, "checkpoint_every = 2\nema_decay = 1e-9\n", "encoder_norm = \"batch\"\n");
  trainOk("--config tiny.toml -o tiny");
  const auto same = readStateDict("tiny/last_weights.pt");
  for (const auto& kv : raw) {
    INFO(kv.key());
    CHECK(torch::allclose(same.at(kv.key()).to(torch::kDouble), kv.value().to(torch::kDouble), 1e-6, 1e-8));
  }
  // A checkpoint without the average (the run configured without it) is refused by name.
  std::string cfg = readFile("plain/config.toml", "t");
  const auto at = cfg.find("ema_decay = ");
  REQUIRE(at != std::string::npos);
  cfg.replace(at, cfg.find('\n', at) - at, "ema_decay = 0.5");
  std::ofstream("plain/config.toml") << cfg;
  const auto r = test::runCommand(trainCmd("-o plain --resume"));
  CHECK(r.exit_code == 1);
  CHECK_THAT(r.err, Catch::Contains("checkpoint.pt: the checkpoint has no weight average (train.ema_decay)"));
}

TEST_CASE("cvml-train: data.augment reaches the training loader") {
  // Same seed and weights: the same losses step for step, unless the training samples are
  // mirrored and turned. (Validation and evaluation datasets are built with no augmentation:
  // train/src/data.cpp, and VigorDatasetOptions::check refuses it for the orientation test.)
  writeConfig("run.toml", 1, "steps_per_epoch = 2\nval_batches = 1\n");
  trainOk("--config run.toml -o plain");
  trainOk("--config run.toml --set data.augment=\"dihedral\" -o turned");
  trainOk("--config run.toml --set data.augment=\"none\" -o again");
  const auto plain = column("plain/metrics_steps.csv", "loss"), turned = column("turned/metrics_steps.csv", "loss");
  REQUIRE(plain.size() == 2);
  REQUIRE(turned.size() == 2);
  CHECK(plain != turned);
  CHECK(column("again/metrics_steps.csv", "loss") == plain);
  CHECK_THAT(readFile("turned/config.toml", "test"), Catch::Contains("augment = 'dihedral'"));
}

TEST_CASE("cvml-train: train.target_sigma_px sets the heat-map target's Gaussian") {
  // The dataset a run's configuration makes (training and evaluation alike: train/src/data.cpp)
  // gives the target exp(-d^2 / 2 sigma^2) around its camera, normalised: read sigma back from
  // the camera's cell and its two neighbours in the camera's row (below). 0 is the paper's 4 px
  // at L = 512, 1 px at 128.
  writeConfig("run.toml", 1);
  const auto sigmaOf = [](const TrainConfig& c) {
    const auto d = makeDataset(c, {c.data.val});
    const auto fields = d->fields();
    std::vector<std::vector<std::uint8_t>> buf;
    loader::SampleOut out;
    for (const auto& f : fields) {
      buf.emplace_back(f.bytes());
      out.field.push_back(buf.back().data());
    }
    d->sample(loader::SampleContext{}, out);
    const auto* target = reinterpret_cast<const float*>(buf[2].data());  // fields: ground, satellite, target, cam
    const auto* cam = reinterpret_cast<const float*>(buf[3].data());
    REQUIRE(fields[2].name == "target");
    REQUIRE(fields[3].name == "cam");
    // The target's grid: k L x k L cells of 1/k px (model.output_subpixels k; 1 for CVR).
    const int k = heatmapSubpixels(c), L = c.model.satellite_size * k;
    REQUIRE(fields[2].shape == std::vector<std::int64_t>{L, L});
    const int row = static_cast<int>(cam[1] * k), col = static_cast<int>(cam[0] * k);
    REQUIRE(col >= 1);
    REQUIRE(col + 1 < L);
    // With u the camera's offset from the centre of its cell, the cells beside it are at u - 1 and
    // u + 1: log(t[col - 1] t[col + 1] / t[col]^2) = (2 u^2 - (u - 1)^2 - (u + 1)^2) / 2 sigma^2
    // = -1 / sigma^2, whatever u.
    const float* t = target + static_cast<std::ptrdiff_t>(row) * L + col;
    return 1 / std::sqrt(-std::log(double(t[-1]) * t[1] / (double(t[0]) * t[0]))) / k;  // in satellite px
  };
  const TrainConfig paper = TrainConfig::load("run.toml", {});
  CHECK(paper.train.target_sigma_px == 0);
  CHECK(sigmaOf(paper) == Approx(1.0).epsilon(1e-3));
  const TrainConfig narrow = TrainConfig::load("run.toml", {"train.target_sigma_px=0.5"});
  CHECK(sigmaOf(narrow) == Approx(0.5).epsilon(1e-3));
  CHECK_THAT(narrow.toToml(), Catch::Contains("target_sigma_px = 0.5"));
  // On the network's finer map (model.output_subpixels = 2: 2 L x 2 L cells, sigma 2 cells = 1 px);
  // CVR, which ignores the option, keeps the L x L target.
  const TrainConfig fine = TrainConfig::load("run.toml", {"model.output_subpixels=2"});
  CHECK(heatmapSubpixels(fine) == 2);
  CHECK(sigmaOf(fine) == Approx(1.0).epsilon(1e-3));
  CHECK(sigmaOf(TrainConfig::load("run.toml", {"model.output_subpixels=2", "train.target_sigma_px=0.5"})) ==
        Approx(0.5).epsilon(1e-3));
  const TrainConfig cvr_fine = TrainConfig::load("run.toml", {"model.output_subpixels=2", "model.arch=\"cvr\""});
  CHECK(heatmapSubpixels(cvr_fine) == 1);
  CHECK(sigmaOf(cvr_fine) == Approx(1.0).epsilon(1e-3));
  CHECK_THROWS_WITH(TrainConfig::load("run.toml", {"train.target_sigma_px=0.05"}),
                    Catch::Contains("train.target_sigma_px must be 0"));
  CHECK_THROWS_WITH(TrainConfig::load("run.toml", {"train.target_sigma_px=-1"}),
                    Catch::Contains("train.target_sigma_px must be 0"));
  // The schedule's final sigma: within range, and only with the cosine whose shape it follows.
  CHECK(paper.train.target_sigma_final_px == 0);
  const TrainConfig coarse_to_fine =
      TrainConfig::load("run.toml", {"train.target_sigma_final_px=0.5", "train.lr_schedule=\"cosine\""});
  CHECK_THAT(coarse_to_fine.toToml(), Catch::Contains("target_sigma_final_px = 0.5"));
  CHECK_THROWS_WITH(TrainConfig::load("run.toml", {"train.target_sigma_final_px=0.5"}),
                    Catch::Contains("needs train.lr_schedule = \"cosine\""));
  CHECK_THROWS_WITH(TrainConfig::load("run.toml", {"train.target_sigma_final_px=0.01", "train.lr_schedule=\"cosine\""}),
                    Catch::Contains("train.target_sigma_final_px must be 0"));
}

TEST_CASE("cvml-train: train.precision = bf16 trains in mixed precision, auto follows the CPU's instructions") {
  // One step from the same weights and batch in float32 and in bfloat16 autocast: the same loss up
  // to bfloat16's rounding, float32 weights written, the choice in the log and the config.
  writeConfig("mp.toml", 1, "steps_per_epoch = 1\nval_batches = 1\n",
              "satellite_stride = 8\nencoder_norm = \"batch\"\nfusion = \"S+M+G\"\n");
  trainOk("--config mp.toml --set model.cells=16 -o mp32");  // the benchmark's grid, N = L / 8
  trainOk("--config mp.toml --set model.cells=16 --set train.precision=\"bf16\" -o mp16");
  const double l32 = column("mp32/metrics_steps.csv", "loss").at(0),
               l16 = column("mp16/metrics_steps.csv", "loss").at(0);
  CHECK(l16 != l32);
  CHECK(l16 == Approx(l32).epsilon(0.02));
  CHECK_THAT(readFile("mp16/log.txt", "test"),
             Catch::Contains("mixed precision, bfloat16 autocast in the training passes"));
  CHECK_THAT(readFile("mp32/log.txt", "test"), !Catch::Contains("precision"));
  for (const auto& kv : readStateDict("mp16/last_weights.pt"))
    if (kv.value().is_floating_point()) CHECK(kv.value().scalar_type() == torch::kFloat);
  const TrainConfig c16 = TrainConfig::load("mp16/config.toml", {});
  CHECK(c16.train.precision == "bf16");
  CHECK(TrainConfig::load("mp32/config.toml", {}).train.precision == "fp32");
  // CVR too.
  trainOk("--config mp.toml --set model.arch=cvr --set train.precision=\"bf16\" -o mpcvr");
  CHECK(std::isfinite(column("mpcvr/metrics_steps.csv", "loss").at(0)));
  // auto: bfloat16 exactly where the CPU has AVX512-BF16 or AMX-BF16, read here independently
  // from the kernel's /proc/cpuinfo flags; float32 on CUDA.
  std::ifstream cpuinfo("/proc/cpuinfo");
  std::string line, flags;
  while (std::getline(cpuinfo, line))
    if (line.rfind("flags", 0) == 0) {
      flags = " " + line.substr(line.find(':') + 1) + " ";
      break;
    }
  if (flags.empty()) {
    WARN("no flags line in /proc/cpuinfo: cpuHasNativeBf16 not cross-checked");
  } else {
    const bool listed =
        flags.find(" avx512_bf16 ") != std::string::npos || flags.find(" amx_bf16 ") != std::string::npos;
    INFO("/proc/cpuinfo lists bfloat16 instructions: " << listed);
    CHECK(cpuHasNativeBf16() == listed);
  }
  TrainConfig::Optim o;
  CHECK_FALSE(trainsInBf16(o, "cpu"));
  o.precision = "bf16";
  CHECK(trainsInBf16(o, "cpu"));
  CHECK(trainsInBf16(o, "cuda"));
  o.precision = "auto";
  CHECK(trainsInBf16(o, "cpu") == cpuHasNativeBf16());
  CHECK_FALSE(trainsInBf16(o, "cuda"));
  trainOk("--config mp.toml --set train.precision=\"auto\" -o mpauto");
  CHECK_THAT(readFile("mpauto/log.txt", "test"),
             Catch::Contains(cpuHasNativeBf16() ? "bfloat16 autocast in the training passes (this CPU has bfloat16 "
                                                  "instructions)"
                                                : "float32 (precision auto: this CPU has no bfloat16 instructions)"));
}

TEST_CASE("cvml-train: the scheduled rate is the one Adam steps with") {
  // Same seed and data: a cosine to lr_final = 1 is the constant rate, step for step; to 0.001
  // over 3 steps the first loss (before any update) is the same and the later ones are not.
  writeConfig("run.toml", 1, "steps_per_epoch = 4\nval_batches = 1\n");
  trainOk("--config run.toml -o constant");
  trainOk("--config run.toml --set train.lr_schedule=\"cosine\" --set train.lr_final=1 -o flat");
  trainOk(
      "--config run.toml --set train.lr_schedule=\"cosine\" --set train.lr_final=0.001 --set train.schedule_steps=3 "
      "-o decayed");
  const auto constant = column("constant/metrics_steps.csv", "loss");
  REQUIRE(constant.size() == 4);
  CHECK(column("flat/metrics_steps.csv", "loss") == constant);
  const auto decayed = column("decayed/metrics_steps.csv", "loss");
  REQUIRE(decayed.size() == 4);
  CHECK(decayed[0] == constant[0]);
  CHECK(decayed[2] != constant[2]);
  CHECK(decayed[3] != constant[3]);
  CHECK(column("decayed/metrics_steps.csv", "lr").back() == Approx(1e-7).epsilon(1e-9));
}

TEST_CASE("cvml-train: target_sigma_final_px trains towards the scheduled sigma's target") {
  // At a constant rate (a cosine to lr_final = 1) so that only the target differs. The trainer's
  // own target (heatmapTargets) at a constant 0.5 px trains as the loader's target at 0.5 px, step
  // for step; a schedule from 1 px down to 0.5 px within one step has the 1-px run's loss at step
  // 0 and, after it, the 0.5-px run's loss (the one small step before it differs) rather than the
  // 1-px run's.
  writeConfig("run.toml", 1, "steps_per_epoch = 3\nval_batches = 1\nlr_schedule = \"cosine\"\nlr_final = 1\n");
  trainOk("--config run.toml -o wide");
  trainOk("--config run.toml --set train.target_sigma_px=0.5 -o narrow");
  trainOk("--config run.toml --set train.target_sigma_px=0.5 --set train.target_sigma_final_px=0.5 -o narrow-own");
  trainOk("--config run.toml --set train.target_sigma_final_px=0.5 --set train.schedule_steps=1 -o to-narrow");
  const auto wide = column("wide/metrics_steps.csv", "loss_out"),
             narrow = column("narrow/metrics_steps.csv", "loss_out");
  const auto own = column("narrow-own/metrics_steps.csv", "loss_out");
  const auto to_narrow = column("to-narrow/metrics_steps.csv", "loss_out");
  REQUIRE(wide.size() == 3);
  REQUIRE(narrow.size() == 3);
  REQUIRE(own.size() == 3);
  REQUIRE(to_narrow.size() == 3);
  for (std::size_t i = 0; i < 3; ++i) {
    INFO("step " << i);
    CHECK(own[i] == Approx(narrow[i]).epsilon(1e-5));
  }
  CHECK(wide[0] != Approx(narrow[0]).epsilon(1e-3));  // the two sigmas' targets differ
  CHECK(to_narrow[0] == Approx(wide[0]).epsilon(1e-5));
  for (std::size_t i = 1; i < 3; ++i) {
    INFO("step " << i);
    CHECK(std::abs(to_narrow[i] - narrow[i]) * 10 < std::abs(to_narrow[i] - wide[i]));
  }
  CHECK_THAT(readFile("to-narrow/log.txt", "test"),
             Catch::Contains("the heat-map target's sigma 1 px, then with the rate's cosine down to 0.5 px"));
  CHECK_THAT(readFile("wide/log.txt", "test"), !Catch::Contains("heat-map target's sigma"));
}

TEST_CASE("cvml-train: beta_final weighs L_sim by the scheduled beta at every step") {
  // A horizon of one step: step 0 at beta = 1e4, every later step at beta_final = 10; the logged
  // loss is loss_out + beta * loss_sim at that step's beta (float rounding of the sum).
  writeConfig("run.toml", 1, "steps_per_epoch = 3\nval_batches = 1\nlr_schedule = \"cosine\"\nlr_final = 1\n");
  trainOk("--config run.toml --set train.beta_final=10 --set train.schedule_steps=1 -o beta-low");
  const auto loss = column("beta-low/metrics_steps.csv", "loss"),
             out = column("beta-low/metrics_steps.csv", "loss_out"),
             sim = column("beta-low/metrics_steps.csv", "loss_sim");
  REQUIRE(loss.size() == 3);
  for (std::size_t i = 0; i < 3; ++i) {
    INFO("step " << i);
    REQUIRE(sim[i] > 1e-3);
    const double beta = i == 0 ? 1e4 : 10;
    CHECK(loss[i] == Approx(out[i] + beta * sim[i]).epsilon(1e-5));
  }
  CHECK_THAT(readFile("beta-low/log.txt", "test"),
             Catch::Contains("L_sim's weight beta 10000, then with the rate's cosine geometrically down to 10"));
}

TEST_CASE("cvml-train: bad input is one clear line before any training") {
  writeConfig("run.toml", 1);
  struct Case {
    std::string args, message;
  };
  std::ofstream("junk.pt") << "not a state dict";
  std::ofstream("typo.toml") << "[train]\nlearning_rate = 1e-4\n";
  fs::create_directories("taken");
  std::ofstream("taken/x") << "x";
  const std::vector<Case> cases = {
      {"--config typo.toml -o r1", "cvml-train: train: typo.toml: train.learning_rate is not a known key"},
      {"--config run.toml --set data.train=missing.txt -o r2", "cvml-train: train: split file "},
      {"--config run.toml --set model.weights=junk.pt -o r3", "cvml-train: train: "},
      {"--config run.toml --set train.lr=-1 -o r4", "cvml-train: train: train.lr must be > 0"},
      {"--config run.toml --set train.epochs=\"two\" -o r5",
       "cvml-train: train: run.toml: train.epochs must be an integer"},
      {"--config run.toml --set data.labels=fixed -o r7",
       "cvml-train: train: data.labels must be corrected or original"},
      {"--config run.toml --set data.augment=rotate -o r8",
       "cvml-train: train: data.augment must be none, mirror or dihedral"},
      {"--config run.toml --set train.lr_schedule=\"step\" -o r9",
       "cvml-train: train: train.lr_schedule must be constant or cosine"},
      {"--config run.toml --set train.lr_final=0 -o r10", "cvml-train: train: train.lr_final must be in (0, 1]"},
      {"--config run.toml --set train.schedule_steps=-5 -o r11",
       "cvml-train: train: train.schedule_steps must be >= 0"},
      {"--config run.toml --set train.lr_schedule=\"cosine\" --set train.lr_decay_start=1 -o r24",
       "cvml-train: train: train.lr_decay_start must be in [0, 1)"},
      {"--config run.toml --set train.schedule_clock=\"wall\" -o r25",
       "cvml-train: train: train.schedule_clock must be steps or time"},
      {"--config run.toml --set train.precision=\"fp16\" -o r31",
       "cvml-train: train: train.precision must be fp32, bf16 or auto"},
      {"--config run.toml --set train.ema_decay=1 -o r32",
       "cvml-train: train: train.ema_decay must be 0 (off) or in (0, 1)"},
      {"--config run.toml --set train.schedule_clock=\"time\" -o r26",
       "cvml-train: train: train.schedule_clock = \"time\" measures the schedule against train.time_limit_s: set it > "
       "0"},
      {"--config run.toml --set train.lr_decay_start=0.5 -o r27",
       "cvml-train: train: train.lr_decay_start, schedule_steps and schedule_clock shape the cosine schedule: they "
       "need train.lr_schedule = \"cosine\""},
      {"--config run.toml --set train.lr_schedule=\"cosine\" --set train.schedule_clock=\"time\" --set "
       "train.time_limit_s=60 --set train.schedule_steps=100 -o r28",
       "cvml-train: train: train.schedule_steps is the horizon of the steps clock: with schedule_clock = \"time\" "
       "the horizon is train.time_limit_s"},
      {"--config run.toml --set train.orientation_negatives=16 -o r12",
       "cvml-train: train: train.orientation_negatives must be within 0 .. 15"},
      {"--config run.toml --set data.dataset=robotcar --set data.map=m.tif --set train.orientation_negatives=1 -o r13",
       "cvml-train: train: train.orientation_negatives turns panoramas: it is for VIGOR"},
      {"--config run.toml --set data.ground_width=136 --set train.orientation_negatives=1 -o r14",
       "cvml-train: train: train.orientation_negatives needs data.ground_width to be a multiple of 16"},
      {"--config run.toml --set train.orientation_negatives=1 --set train.orientation_right_angle_share=1.5 -o r15",
       "cvml-train: train: train.orientation_right_angle_share must be within 0 .. 1"},
      {"--config run.toml --set train.orientation_right_angle_share=0.6 -o r16",
       "cvml-train: train: train.orientation_right_angle_share weighs the orientation negatives' turns: it needs "
       "train.orientation_negatives > 0"},
      {"--config run.toml --set train.orientation_negatives=1 --set train.orientation_negatives_fraction=0 -o r22",
       "cvml-train: train: train.orientation_negatives_fraction must be within (0, 1]"},
      {"--config run.toml --set train.orientation_negatives_fraction=0.5 -o r23",
       "cvml-train: train: train.orientation_negatives_fraction is the share of each batch that gets the orientation "
       "negatives: it needs train.orientation_negatives > 0"},
      {"--config run.toml --set model.decoder_norm=group -o r17",
       "cvml-train: train: model.decoder_norm must be none or batch"},
      {"--config run.toml --set model.matching_gain=0 -o r18",
       "cvml-train: train: model.matching_gain must be within (0, 1000]"},
      {"--config run.toml --set model.fusion=S+G --set model.matching_gain=2 -o r19",
       "cvml-train: train: model.matching_gain scales the matching scores in the decoder: fusion S+G has none"},
      {"--config run.toml --set model.ground_every_stage=true -o r33",
       "cvml-train: train: model.ground_every_stage needs a fusion with the ground descriptor (S+G or S+M+G)"},
      {"--config run.toml --set model.encoder_norm=layer -o r20",
       "cvml-train: train: model.encoder_norm must be none or batch"},
      {"--config run.toml --set model.encoder_norm=batch --set model.weights=run.toml -o r21",
       "cvml-train: train: model.weights are torchvision's vgg16, without batch norms: they need model.encoder_norm = "
       "none"},
      {"--config run.toml -o taken", "cvml-train: train: taken exists (use --overwrite"},
      {"--config run.toml -o taken --overwrite", "cvml-train: train: taken exists and is not a cvml-train run folder"},
      {"-o nothing --resume", "cvml-train: train: nothing/config.toml: config file not found"},
  };
  for (const auto& c : cases) {
    INFO(c.args);
    const auto r = test::runCommand(trainCmd(c.args));
    CHECK(r.exit_code == 1);
    CHECK_THAT(r.err, Catch::StartsWith(c.message));
    CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  }
  // A weights file of the wrong shape names the key and both shapes.
  CHECK(
      test::runCommand("/usr/bin/python3 -c \"import torch; torch.save({'features.0.weight': torch.zeros(64, 3, 3, 3), "
                       "'features.0.bias': torch.zeros(64)}, 'wide.pt')\"")
          .exit_code == 0);
  const auto r = test::runCommand(trainCmd("--config run.toml --set model.weights=wide.pt -o r6"));
  CHECK(r.exit_code == 1);
  CHECK_THAT(r.err, Catch::Contains("features.0.weight has shape [64, 3, 3, 3], the model expects [4, 3, 3, 3]"));
  CHECK_FALSE(fs::exists("r6/checkpoint.pt"));
}

TEST_CASE("weights: a torchvision VGG16 state dict fills both encoders") {
  // torchvision's key layout (features.N for the convs, classifier.* ignored), random values.
  REQUIRE(test::runCommand("/usr/bin/python3 -c \"import torch\nidx=[0,2,5,7,10,12,14,17,19,21,24,26,28]\n"
                           "w=[64,64,128,128,256,256,256,512,512,512,512,512,512]\nsd={}\nc=3\ntorch.manual_seed(0)\n"
                           "for i,o in zip(idx,w):\n  sd[f'features.{i}.weight']=torch.randn(o,c,3,3); "
                           "sd[f'features.{i}.bias']=torch.randn(o); c=o\n"
                           "sd['classifier.0.weight']=torch.randn(4,4)\ntorch.save(sd,'vgg16.pth')\"")
              .exit_code == 0);
  Vgg16 g(1.0, 0.8), s(1.0, 0.8);
  loadImageNetVgg16("vgg16.pth", g, s);
  const auto dict = readStateDict("vgg16.pth");
  const auto& idx = Vgg16Impl::torchvisionIndices();
  for (std::size_t i = 0; i < idx.size(); ++i) {
    const at::Tensor w = dict.at("features." + std::to_string(idx[i]) + ".weight");
    CHECK(torch::equal(g->convs[i]->weight, w));
    CHECK(torch::equal(s->convs[i]->weight, w));
    CHECK(torch::equal(g->convs[i]->bias, dict.at("features." + std::to_string(idx[i]) + ".bias")));
  }
  Vgg16 narrow(0.5, 0.8), narrow2(0.5, 0.8);
  CHECK_THROWS_WITH(loadImageNetVgg16("vgg16.pth", narrow, narrow2),
                    Catch::Contains("features.0.weight has shape [64, 3, 3, 3], the model expects [32, 3, 3, 3]"));
}

TEST_CASE("model: an independent PyTorch implementation gives the same heat maps from cvml's exported weights") {
  struct Variant {
    Fusion fusion;
    Norm norm, encoder_norm;
    int subpixels;
  };
  for (const Variant v :
       {Variant{Fusion::kSM, Norm::kNone, Norm::kNone, 1}, Variant{Fusion::kSMG, Norm::kNone, Norm::kNone, 1},
        Variant{Fusion::kSMG, Norm::kBatch, Norm::kBatch, 1}, Variant{Fusion::kSMG, Norm::kBatch, Norm::kBatch, 2}})
    for (bool nhwc : {false, true}) {  // cvml-train's CPU runs are NHWC (model.hpp)
      const Fusion f = v.fusion;
      ModelOptions o;
      o.satellite_size = 128;
      o.cells = 4;
      o.ground_height = 64;
      o.ground_width = 128;
      o.width = 0.125;
      o.fusion = f;
      o.decoder_norm = v.norm;
      o.encoder_norm = v.encoder_norm;
      o.output_subpixels = v.subpixels;
      torch::manual_seed(11);
      CrossViewNet net(o);
      net->setChannelsLast(nhwc);
      net->eval();
      // Non-trivial SAFA and decoder weights: perturb every parameter a little; batch norms get
      // running statistics of their own (mean N(0, 0.1), variance in 0.5 .. 2).
      {
        torch::NoGradGuard ng;
        for (auto& p : net->parameters()) p.add_(torch::randn_like(p) * 0.01);
        for (auto& b : net->named_buffers()) {
          if (b.key().find("running_mean") != std::string::npos) b.value().normal_(0, 0.1);
          if (b.key().find("running_var") != std::string::npos) b.value().uniform_(0.5, 2);
        }
      }
      saveStateDict(*net, "w.pt");
      const torch::Tensor ground = torch::randn({2, 3, 64, 128}), sat = torch::randn({2, 3, 128, 128});
      c10::Dict<std::string, at::Tensor> in;
      in.insert("ground", ground);
      in.insert("satellite", sat);
      const auto bytes = torch::pickle_save(c10::IValue(in));
      std::ofstream("in.pt", std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
      torch::NoGradGuard ng;
      const NetOutput out = net->forward(ground, sat);
      const torch::Tensor heat = torch::softmax(out.logits.flatten(1), 1).view(out.logits.sizes());
      const auto r = test::runCommand("/usr/bin/python3 " +
                                      quote(fs::path(CVML_TEST_DATA_DIR).parent_path() / "train" / "reference_net.py") +
                                      " w.pt in.pt out.pt 128 4 8 " + fusionName(f) + " " + normName(v.norm) + " " +
                                      normName(v.encoder_norm) + " " + std::to_string(v.subpixels));
      INFO(r.err);
      REQUIRE(r.exit_code == 0);
      const auto ref = readStateDict("out.pt");
      INFO("fusion " << fusionName(f) << ", decoder_norm " << normName(v.norm) << ", encoder_norm "
                     << normName(v.encoder_norm) << ", output_subpixels " << v.subpixels
                     << (nhwc ? ", NHWC" : ", NCHW"));
      const std::int64_t side = 128 * v.subpixels;
      REQUIRE(heat.sizes() == torch::IntArrayRef{2, side, side});
      REQUIRE(ref.at("heatmap").sizes() == heat.sizes());
      CHECK((ref.at("heatmap") - heat).abs().max().item<float>() < 1e-4f);
      CHECK((ref.at("matching") - out.matching).abs().max().item<float>() < 1e-5f);
      CHECK(heat.max().item<float>() >
            2.0f / static_cast<float>(side * side));  // not flat: the comparison means something
    }
}

TEST_CASE("cvml-train: the CVR baseline trains and reports the sigma of its validation errors") {
  writeConfig("run.toml", 2);
  trainOk("--config run.toml --set model.arch=cvr -o cvr");
  const auto sigma = column("cvr/metrics_epochs.csv", "cvr_sigma_px");
  const auto mean = column("cvr/metrics_epochs.csv", "val_mean_m");
  REQUIRE(sigma.size() == 2);
  // sigma is the per-axis RMS in pixels; the mean error in metres is at most sqrt(2) sigma * m/px.
  const double mpp = 0.113248 * 640 / 128;
  for (std::size_t i = 0; i < sigma.size(); ++i) {
    CHECK(sigma[i] > 0);
    CHECK(mean[i] <= std::sqrt(2.0) * sigma[i] * mpp + 1e-9);
  }
}

TEST_CASE("cvml-train: early stop ends the run once validation stops improving") {
  // lr 1e-30: Adam's steps (~lr) vanish below float precision, so the validation error of
  // epoch 1 equals epoch 0's -- not better -- and early_stop = 1 ends the run there.
  writeConfig("run.toml", 5, "early_stop = 1\n");
  trainOk("--config run.toml --set train.lr=1e-30 -o es");
  const auto val = column("es/metrics_epochs.csv", "val_mean_m");
  REQUIRE(val.size() == 2);
  CHECK(val[0] == val[1]);
  CHECK_THAT(readFile("es/log.txt", "test"), Catch::Contains("early stop after 1 validations"));
}

TEST_CASE("cvml-train: val_every validates every k-th epoch and always the last") {
  // 5 epochs at val_every = 2: epochs 1 and 3 by the period, 4 as the run's last; 0 and 2 not.
  writeConfig("run.toml", 5, "val_every = 2\nsteps_per_epoch = 2\n");
  trainOk("--config run.toml -o ve");
  const auto val = column("ve/metrics_epochs.csv", "val_mean_m");
  const auto prob = column("ve/metrics_epochs.csv", "val_mean_prob_gt");
  REQUIRE(val.size() == 5);
  for (std::size_t e = 0; e < val.size(); ++e) {
    INFO("epoch " << e);
    const bool expected = e == 1 || e == 3 || e == 4;
    CHECK(std::isfinite(val[e]) == expected);
    CHECK(std::isfinite(prob[e]) == expected);
  }
  CHECK(column("ve/metrics_epochs.csv", "steps") == std::vector<double>{2, 4, 6, 8, 10});
  const std::string log = readFile("ve/log.txt", "test");
  CHECK_THAT(log, Catch::Contains("epoch 0: train loss") && Catch::Contains("(validation every 2 epochs)"));
  // The best epoch is the validated one with the lowest validation mean.
  std::size_t best = 1;
  for (std::size_t e : {3, 4})
    if (val[e] < val[best]) best = e;
  CHECK_THAT(log, Catch::Contains("(epoch " + std::to_string(best) + ")"));
  const TrainConfig saved = TrainConfig::load("ve/config.toml", {});
  CHECK(saved.train.val_every == 2);
  // A time limit ends the run in its first epoch (1 us: after one step): validated although
  // epoch 0 is not on the period.
  writeConfig("run.toml", 50, "val_every = 3\ntime_limit_s = 1e-6\n");
  trainOk("--config run.toml -o ve-tl");
  const auto tl = column("ve-tl/metrics_epochs.csv", "val_mean_m");
  REQUIRE(tl.size() == 1);
  CHECK(std::isfinite(tl[0]));
  CHECK(fs::is_regular_file("ve-tl/best_weights.pt"));
  // And 0 is refused, naming the key.
  const auto r = test::runCommand(trainCmd("--config run.toml --set train.val_every=0 -o ve0"));
  CHECK(r.exit_code != 0);
  CHECK_THAT(r.err, Catch::Contains("train.val_every must be >= 1"));
  CHECK_FALSE(fs::exists("ve0"));
}

TEST_CASE("cvml-train: a time limit ends the run early with validated weights") {
  // The limit is checked after every step. A budget of 1 microsecond is spent by the first step
  // on any machine, so the run ends after exactly one step of the first of 50 epochs -- a bound
  // that does not depend on how fast the machine is -- and that epoch is still validated and saved.
  writeConfig("run.toml", 50, "time_limit_s = 1e-6\n");
  trainOk("--config run.toml -o tl");
  const auto val = column("tl/metrics_epochs.csv", "val_mean_m");
  CHECK(val.size() == 1);
  const auto steps = column("tl/metrics_epochs.csv", "steps");
  CHECK(steps.at(0) == 1);
  CHECK(fs::is_regular_file("tl/best_weights.pt"));
  CHECK(fs::is_regular_file("tl/last_weights.pt"));
  CHECK_THAT(readFile("tl/log.txt", "test"), Catch::Contains("the time limit of 1e-06 s is reached after 1 steps"));
}

TEST_CASE("cvml-train: the learning benchmark's configurations load and train") {
  // bench/learn/*.toml are read only by bench/learn.sh, which CI does not run in full: a key that
  // a later change renames or refuses must fail here, not an hour into the benchmark. Each trains
  // one step (a 1 us time limit, as above) on the small synthetic tree, both models, with the
  // data paths learn.sh sets.
  const fs::path bench = test::dataDir().parent_path().parent_path() / "bench" / "learn";
  const fs::path s = test::synthSmall();
  const std::string vigor =
      "--config " + quote(bench / "vigor.toml") + " --set data.root=" + quote(s / "vigor") +
      " --set data.train=" + quote(s / "vigor/splits/NewYork/pano_label_balanced__corrected.txt") +
      " --set data.val=" + quote(s / "vigor/splits/NewYork/same_area_balanced_test__corrected.txt") +
      " --set train.time_limit_s=1e-6 --set train.val_batches=1 --threads 1";
  const std::string robotcar = "--config " + quote(bench / "robotcar.toml") +
                               " --set data.root=" + quote(s / "robotcar") +
                               " --set data.map=" + quote(s / "world/satellite.tif") +
                               " --set train.time_limit_s=1e-6 --set train.val_batches=1 --threads 1";
  for (const auto& [name, args] :
       std::vector<std::pair<std::string, std::string>>{{"vigor", vigor},
                                                        {"vigor-cvr", vigor + " --set model.arch=cvr"},
                                                        {"robotcar", robotcar},
                                                        {"robotcar-cvr", robotcar + " --set model.arch=cvr"}}) {
    INFO(name);
    trainOk(args + " -o " + name);
    CHECK(column(name + "/metrics_epochs.csv", "steps").at(0) == 1);
    CHECK(fs::is_regular_file(fs::path(name) / "best_weights.pt"));
  }
  // The run folder holds the benchmark's own choices (README, "Learning benchmark").
  const TrainConfig v = TrainConfig::load("vigor/config.toml", {});
  CHECK(v.model.cells == 16);
  CHECK(v.data.ground_width == 256);
  CHECK(v.data.ground_height == 128);
  CHECK(modelOptions(v).satellite_stride == 8);
  CHECK(modelOptions(v).fusion == Fusion::kSMG);
  CHECK(modelOptions(v).encoder_norm == Norm::kBatch);
  CHECK(modelOptions(v).keep_prob == 1.0);  // no dropout before the encoders' norms (both models)
  CHECK(v.train.val_every == 4);
  CHECK(v.train.orientation_negatives == 1);
  CHECK(v.train.orientation_negatives_fraction == 0.125);
  CHECK(v.train.schedule_clock == "time");
  CHECK(v.train.precision == "auto");
  CHECK(v.train.lr == 1.6e-3);  // the network's; learn.sh gives CVR 8e-4
  CHECK(TrainConfig::load("robotcar/config.toml", {}).model.cells == 4);
}
