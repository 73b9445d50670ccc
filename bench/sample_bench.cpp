// cvml's patch sampler alone (no PNG encoding): patches/s over the poses of a RobotCar root.
//   cvml-bench-sample MAP ROBOTCAR_ROOT THREADS [PATCH_SIZE]
// Prints {"what": "cvml sampler", "threads": T, "patches": N, "patches_per_s": R}.
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <opencv2/core.hpp>
#include <thread>
#include <vector>

#include "cvml/data/poses.hpp"
#include "cvml/data/sampler.hpp"

using namespace cvml;

int main(int argc, char** argv) {
  if (argc < 4) {
    std::fprintf(stderr, "usage: cvml-bench-sample MAP ROBOTCAR_ROOT THREADS [PATCH_SIZE]\n");
    return 2;
  }
  const int threads = std::atoi(argv[3]);
  cv::setNumThreads(1);  // the threads below are the only ones
  std::vector<data::Pose> poses;
  for (const char* s : {"training", "validation", "test1", "test2", "test3"}) {
    const auto p = data::readRobotCarSplitPoses(argv[2], s);
    poses.insert(poses.end(), p.begin(), p.end());
  }
  const geo::RasterReader map(argv[1], "bench");
  data::SamplerOptions so;
  so.patch_size = argc > 4 ? std::atoi(argv[4]) : 800;
  so.edge = data::EdgePolicy::kPad;
  data::PatchSampler sampler(map, geo::Crs::fromEpsg(32630), so);
  std::vector<data::PatchGeometry> g;
  // Each pose 4 times with different random offsets (keys), as epochs of training would.
  for (std::size_t rep = 0; rep < 4; ++rep)
    for (std::size_t i = 0; i < poses.size(); ++i)
      g.push_back(sampler.geometries(sampler.toMap(poses[i]), rep * poses.size() + i).at(0));
  const auto td = std::chrono::steady_clock::now();
  sampler.prepare(threads);  // decode + prefilter (counted in patches_per_s, reported alone too)
  const double decode_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - td).count();
  const auto t0 = std::chrono::steady_clock::now();
  std::atomic<std::size_t> next{0};
  std::atomic<std::uint64_t> sink{0};
  const auto work = [&] {
    std::vector<std::uint8_t> rgb(static_cast<std::size_t>(so.patch_size) * so.patch_size * 3);
    for (std::size_t i; (i = next++) < g.size();) {
      sampler.warp(g[i], rgb.data());
      sink += rgb[rgb.size() / 2];
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf(
      "{\"what\": \"cvml sampler\", \"threads\": %d, \"patches\": %zu, \"patches_per_s\": %.2f, "
      "\"decode_s\": %.3f, \"warp_only_patches_per_s\": %.2f}\n",
      threads, g.size(), g.size() / (s + decode_s), decode_s, g.size() / s);
  return sink == 0xffffffffffffffffULL;
}
