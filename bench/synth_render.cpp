// Rendering throughput of cvml-synth's renderers (issue: cvml-synth benchmark).
// Prints one JSON object per measurement. Not a test: run by hand, `build/bin/cvml-bench-synth`.
#include <chrono>
#include <cstdio>
#include <thread>

#include "cvml/synth/render.hpp"
#include "cvml/synth/world.hpp"

using namespace cvml::synth;
using Clock = std::chrono::steady_clock;

int main() {
  WorldOptions wo;  // Oxford, 400 m x 400 m, seed 1
  const auto t0 = Clock::now();
  const World world = World::generate(wo);
  const double gen_s = std::chrono::duration<double>(Clock::now() - t0).count();
  std::printf("{\"what\": \"world generation\", \"seconds\": %.3f, \"buildings\": %zu, \"trees\": %zu}\n", gen_s,
              world.buildings().size(), world.trees().size());
  const cvml::geo::Vec2 c = 0.5 * (world.lo() + world.hi());
  for (const Sampling sampling : {Sampling::kSensor, Sampling::kPoint}) {
    const SatelliteRenderer sat(world, Appearance::forTime(0), sampling);
    for (int threads : {1, 2}) {
      const int size = 2048;
      const auto s0 = Clock::now();
      const cv::Mat img =
          sat.render(cvml::geo::Affine2::translation(c.x - size / 2, c.y - size / 2), size, size, threads);
      const double s = std::chrono::duration<double>(Clock::now() - s0).count();
      std::printf("{\"what\": \"satellite, %s sampling\", \"threads\": %d, \"mpx_per_s\": %.2f}\n",
                  sampling == Sampling::kSensor ? "sensor" : "point", threads, size * size / 1e6 / s);
    }
  }
  const GroundRenderer ground(world, Appearance::forTime(0));
  for (int w : {1024, 2048}) {
    const int n = w == 1024 ? 8 : 4;
    const auto s0 = Clock::now();
    for (int i = 0; i < n; ++i) {
      PanoramaCamera cam;
      cam.position_wpx = c + cvml::geo::Vec2{37.0 * i, 11.0 * i};
      cam.width = w;
      cam.height = w / 2;
      ground.renderPanorama(cam);
    }
    const double s = std::chrono::duration<double>(Clock::now() - s0).count();
    std::printf("{\"what\": \"panorama %dx%d\", \"threads\": 1, \"per_s\": %.2f}\n", w, w / 2, n / s);
  }
  {
    const int n = 16;
    const auto s0 = Clock::now();
    for (int i = 0; i < n; ++i) {
      PinholeCamera cam;
      cam.position_wpx = c + cvml::geo::Vec2{23.0 * i, 5.0 * i};
      cam.heading_deg = 20.0 * i;
      ground.renderPinhole(cam);
    }
    const double s = std::chrono::duration<double>(Clock::now() - s0).count();
    std::printf("{\"what\": \"pinhole 512x384\", \"threads\": 1, \"per_s\": %.2f}\n", n / s);
  }
  return 0;
}
