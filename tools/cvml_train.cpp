// cvml-train: trains the paper's network (or the CVR baseline) on VIGOR or RobotCar.
#include <filesystem>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/tools/cli.hpp"
#include "cvml/train/model.hpp"
#include "cvml/train/trainer.hpp"

namespace fs = std::filesystem;
using namespace cvml;

int main(int argc, char** argv) {
  CLI::App app{
      "Trains the network of Xia et al. (ECCV 2022) or the CVR baseline, fed by cvml's shared-memory\n"
      "loader. The run folder gets the resolved config.toml, log.txt, metrics_steps.csv,\n"
      "metrics_epochs.csv, checkpoint.pt (resumable) and best/last_weights.pt (torch.load-able).\n\n"
      "Examples:\n"
      "  cvml-train --config run.toml -o runs/vigor_same\n"
      "  cvml-train --config run.toml --set train.lr=1e-4 --set model.width=0.125 -o runs/cpu\n"
      "  cvml-train -o runs/cpu --resume                 # after a kill or Ctrl-C\n"
      "  cvml-train --config run.toml --set model.arch=cvr -o runs/cvr\n",
      "cvml-train"};
  tools::CommonOptions common;
  tools::addCommonOptions(app, common, tools::kWithOverwrite);
  fs::path config, output;
  std::vector<std::string> sets;
  bool resume = false;
  std::string device;
  int threads = -1;
  app.add_option("--config", config, "Run configuration (TOML; see README for every key)");
  app.add_option("--set", sets, "Override one key: section.key=value (repeatable)");
  app.add_option("-o,--output", output, "Run folder (refused if it exists, unless --overwrite or --resume)")
      ->required();
  app.add_flag("--resume", resume, "Continue the run in --output from its checkpoint");
  app.add_option("--device", device, "cpu or cuda (overrides train.device)")->check(CLI::IsMember({"cpu", "cuda"}));
  app.add_option("--threads", threads, "LibTorch intra-op threads (overrides train.threads; 0 = all cores)")
      ->check(CLI::Range(0, 1024));
  return tools::runTool(app, argc, argv, common, [&] {
    if (resume && common.overwrite) throw Error("train", "--resume and --overwrite exclude each other");
    if (config.empty() && !resume) throw Error("train", "--config is required (unless --resume)");
    if (!device.empty()) sets.push_back("train.device=\"" + device + "\"");
    if (threads >= 0) sets.push_back("train.threads=" + std::to_string(threads));
    log::debug("cvml-train: {}", train::tuneCpuRuntime());
    train::TrainOptions o;
    o.config = train::TrainConfig::load(config.empty() ? output / "config.toml" : config, sets);
    o.run_dir = output;
    o.overwrite = common.overwrite;
    o.resume = resume;
    const auto r = train::runTraining(o);
    log::info("cvml-train: {} epochs, {} steps, best validation mean error {:.3f} m", r.epochs, r.steps,
              r.best_val_mean_m);
  });
}
