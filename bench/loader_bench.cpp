// bench/loader's cvml side: batches per second of the shared-memory loader on a cvml-synth tree,
// and what the trainer pays per batch (the torch views, plus normalisation with uint8 storage).
//
//   cvml-bench-loader robotcar ROOT MAP WORKERS STORAGE BATCHES
//   cvml-bench-loader vigor ROOT SPLIT WORKERS STORAGE BATCHES
// Prints one JSON line. Memory: the peak RSS of the parent and of each worker (VmHWM; the shared
// mosaic and slots count in every process that touched them) and their proportional set size
// (Pss: shared pages divided among the processes that map them -- the machine's real cost).
#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <string>

#include "cvml/common/error.hpp"
#include "cvml/loader/datasets.hpp"
#include "cvml/loader/loader.hpp"
#include "cvml/train/torch_batch.hpp"

using namespace cvml;
using namespace cvml::loader;

namespace {
double statusKb(int pid, const std::string& file, const std::string& key) {
  std::ifstream in("/proc/" + (pid ? std::to_string(pid) : std::string("self")) + "/" + file);
  std::string k;
  double v = 0;
  std::string rest;
  while (in >> k) {
    if (k == key) {
      in >> v;
      return v;
    }
    std::getline(in, rest);
  }
  return 0;
}
}  // namespace

int main(int argc, char** argv) try {
  if (argc != 7) {
    std::cerr << "usage: cvml-bench-loader robotcar|vigor ROOT MAP|SPLIT WORKERS uint8|float32 BATCHES\n";
    return 2;
  }
  const std::string kind = argv[1];
  const int workers = std::stoi(argv[4]);
  const Storage storage = parseStorage(argv[5]);
  const int batches = std::stoi(argv[6]);
  std::shared_ptr<Dataset> ds;
  ImageFormat fmt{storage, Normalization::kImageNet};
  if (kind == "robotcar") {
    RobotCarDatasetOptions o;
    o.root = argv[2];
    o.map = argv[3];
    o.split = "training";
    o.sampler.mode = data::SampleMode::kTrain;
    o.sampler.edge = data::EdgePolicy::kPad;
    o.format = fmt;
    ds = std::make_shared<RobotCarDataset>(o);
  } else {
    VigorDatasetOptions o;
    o.root = argv[2];
    o.split = argv[3];
    o.city = "NewYork";
    o.semi_positives = true;
    o.orientation_noise_deg = 10;
    o.format = fmt;
    ds = std::make_shared<VigorDataset>(o);
  }
  LoaderOptions lo;
  lo.workers = workers;
  lo.batch_size = 8;
  if (const char* p = std::getenv("CVML_BENCH_PREFETCH")) lo.prefetch = std::atoi(p);  // experiments
  const auto t_start = std::chrono::steady_clock::now();
  Loader l(ds, lo);
  const auto pids = l.workerPids();
  double trainer_s = 0;
  int got = 0;
  std::uint64_t epoch = 0;
  std::chrono::steady_clock::time_point t0;
  double checksum = 0;
  while (got < batches + 1) {
    auto b = l.next();
    if (!b) {
      l.start({++epoch, 0});
      continue;
    }
    const auto c0 = std::chrono::steady_clock::now();
    const train::TorchBatch t = train::toTorch(*b);
    const at::Tensor g = train::normaliseImages(t["ground"], Normalization::kImageNet);
    const at::Tensor s = train::normaliseImages(t["satellite"], Normalization::kImageNet);
    checksum += g.index({0, 0, 0, 0}).item<float>() + s.index({0, 0, 0, 0}).item<float>();
    const auto c1 = std::chrono::steady_clock::now();
    if (got == 0)
      t0 = c1;  // the first batch includes start-up: timed separately
    else
      trainer_s += std::chrono::duration<double>(c1 - c0).count();
    ++got;
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double startup = std::chrono::duration<double>(t0 - t_start).count();
  double rss_mb = statusKb(0, "status", "VmHWM:") / 1024, pss_mb = statusKb(0, "smaps_rollup", "Pss:") / 1024;
  for (int pid : pids) {
    rss_mb += statusKb(pid, "status", "VmHWM:") / 1024;
    pss_mb += statusKb(pid, "smaps_rollup", "Pss:") / 1024;
  }
  std::printf(
      "{\"side\": \"cvml\", \"dataset\": \"%s\", \"workers\": %d, \"storage\": \"%s\", \"batch\": 8, \"batches\": %d, "
      "\"samples_per_s\": %.2f, \"startup_s\": %.2f, \"trainer_ms_per_batch\": %.3f, \"wait_fraction\": %.3f, "
      "\"rss_sum_mb\": %.1f, \"pss_sum_mb\": %.1f, \"shared_mb\": %.1f, \"checksum\": %.3f}\n",
      kind.c_str(), workers, argv[5], batches, batches * 8 / secs, startup, 1000 * trainer_s / batches,
      l.stats().wait_seconds / (secs + startup), rss_mb, pss_mb, l.stats().shared_bytes / 1048576.0, checksum);
  return 0;
} catch (const std::exception& e) {
  std::cerr << "cvml-bench-loader: " << e.what() << "\n";
  return 1;
}
