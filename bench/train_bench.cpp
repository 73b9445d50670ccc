// bench/train's cvml side: the time of one training step (forward + backward + Adam) of the
// paper's network on synthetic inputs, and of one inference pass, with the LibTorch it was built
// against. Builds with -DCVML_TORCH_ONLY=ON (no GDAL/OpenCV/OpenImageIO), e.g. against PyTorch's
// bundled LibTorch on a GPU machine.
//
//   cvml-bench-train L N WIDTH FLOOR BATCH THREADS STEPS GROUND_H GROUND_W DEVICE [WEIGHTS_OUT]
// Prints one JSON line; WEIGHTS_OUT gets the initial state dict (for bench/train/peer.py).
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>

#include "cvml/common/error.hpp"
#include "cvml/train/losses.hpp"
#include "cvml/train/model.hpp"
#include "cvml/train/weights.hpp"

using namespace cvml::train;
using Clock = std::chrono::steady_clock;

int main(int argc, char** argv) try {
  if (argc < 11) {
    std::cerr
        << "usage: cvml-bench-train L N WIDTH FLOOR BATCH THREADS STEPS GROUND_H GROUND_W cpu|cuda [WEIGHTS_OUT]\n";
    return 2;
  }
  ModelOptions o;
  o.satellite_size = std::stoi(argv[1]);
  o.cells = std::stoi(argv[2]);
  o.width = std::stod(argv[3]);
  o.decoder_floor = std::stoi(argv[4]);
  const int batch = std::stoi(argv[5]), threads = std::stoi(argv[6]), steps = std::stoi(argv[7]);
  o.ground_height = std::stoi(argv[8]);
  o.ground_width = std::stoi(argv[9]);
  const bool cuda = std::string(argv[10]) == "cuda";
  const bool tuned = !std::getenv("CVML_NO_CPU_TUNING");
  const std::string tuning = tuned ? tuneCpuRuntime() : "defaults";
  if (threads > 0) at::set_num_threads(threads);
  torch::manual_seed(0);
  CrossViewNet net(o);
  if (argc > 11) saveStateDict(*net, argv[11]);
  const torch::Device dev = cuda ? torch::kCUDA : torch::kCPU;
  net->to(dev);
  const bool channels_last = !cuda && !std::getenv("CVML_NCHW");
  net->setChannelsLast(channels_last);
  const int L = o.satellite_size;
  const torch::Tensor ground = torch::randn({batch, 3, o.ground_height, o.ground_width}).to(dev);
  const torch::Tensor sat = torch::randn({batch, 3, L, L}).to(dev);
  // A Gaussian target around a fixed pixel per sample.
  const torch::Tensor yy = torch::arange(L).to(torch::kFloat).add(0.5).view({1, L, 1});
  const torch::Tensor xx = torch::arange(L).to(torch::kFloat).add(0.5).view({1, 1, L});
  const torch::Tensor cx = torch::linspace(L * 0.3, L * 0.7, batch).view({batch, 1, 1});
  torch::Tensor target = torch::exp(-((xx - cx).pow(2) + (yy - cx).pow(2)) / (2 * 16.0 * L / 512 * L / 512));
  target = (target / target.sum({1, 2}, true)).to(dev);
  torch::optim::Adam adam(net->parameters(), torch::optim::AdamOptions(1e-4));
  const auto sync = [&] {
    if (cuda) torch::cuda::synchronize();
  };
  double loss_value = 0, step_s = 0, fwd_s = 0, bwd_s = 0;
  const auto secs = [](Clock::time_point a, Clock::time_point b) {
    return std::chrono::duration<double>(b - a).count();
  };
  for (int s = -2; s < steps; ++s) {  // two warm-up steps
    sync();
    const auto t0 = Clock::now();
    net->train();
    const NetOutput out = net->forward(ground, sat);
    const torch::Tensor loss = heatmapLoss(out.logits, target) + kDefaultBeta * infoNceLoss(out.matching, target);
    sync();
    const auto t1 = Clock::now();
    adam.zero_grad();
    loss.backward();
    sync();
    const auto t2 = Clock::now();
    adam.step();
    loss_value = loss.item<double>();
    sync();
    if (s >= 0) {
      step_s += secs(t0, Clock::now());
      fwd_s += secs(t0, t1);
      bwd_s += secs(t1, t2);
    }
  }
  // Inference: one pair, eval mode.
  net->eval();
  torch::NoGradGuard ng;
  double infer_s = 0;
  const int reps = 5;
  for (int r = -1; r < reps; ++r) {
    sync();
    const auto t0 = Clock::now();
    const NetOutput out = net->forward(ground.slice(0, 0, 1), sat.slice(0, 0, 1));
    (void)torch::softmax(out.logits.flatten(1), 1);
    sync();
    if (r >= 0) infer_s += std::chrono::duration<double>(Clock::now() - t0).count();
  }
  std::printf(
      "{\"side\": \"cvml\", \"L\": %d, \"N\": %d, \"width\": %g, \"batch\": %d, \"threads\": %d, \"parameters\": %lld, "
      "\"step_s\": %.4f, \"forward_s\": %.4f, \"backward_s\": %.4f, \"infer_pair_s\": %.4f, \"last_loss\": %.4f, "
      "\"device\": \"%s\", \"memory_format\": \"%s\", "
      "\"cpu_runtime\": \"%s\"}\n",
      L, o.cells, o.width, batch, threads, static_cast<long long>(parameterCount(*net)), step_s / steps, fwd_s / steps,
      bwd_s / steps, infer_s / reps, loss_value, cuda ? "cuda" : "cpu", channels_last ? "channels_last" : "nchw",
      tuning.c_str());
  return 0;
} catch (const std::exception& e) {
  std::cerr << "cvml-bench-train: " << e.what() << "\n";
  return 1;
}
