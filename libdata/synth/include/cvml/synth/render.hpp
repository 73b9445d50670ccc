#pragma once
// Renderers over a synth::World: an orthographic satellite view with texture noise and cast
// shadows, and a ground-level view (equirectangular panorama or pinhole camera) by column
// ray marching over the 2.5-D world with correct occlusion.
//
// Both are pure functions of the sample positions: a pixel's colour depends only on the world
// around its centre on its grid (and the appearance), so an image rendered in blocks, or a tile
// rendered on its own, is bit-identical to the same pixels of any other render on the same grid.
// Images are cv::Mat CV_8UC3 in RGB order (convert before cv::imwrite, which expects BGR).

#include <memory>
#include <opencv2/core.hpp>
#include <string>

#include "cvml/geo/affine.hpp"
#include "cvml/synth/world.hpp"

namespace cvml::synth {

// Lighting and colour balance of one "time" (the across-time setting).
struct Appearance {
  double sun_azimuth_deg = 150.0;   // compass bearing of the sun (0 = north, clockwise)
  double sun_elevation_deg = 48.0;  // above the horizon, (5, 90]
  Rgb gain{1.0f, 1.0f, 1.0f};       // per-channel colour balance
  double brightness = 1.0;
  double noise = 1.0;             // texture noise amplitude (0 = flat colours)
  double shadow_darkness = 0.55;  // multiplier inside shadows
  // Presets: 0 = late-morning summer, 1 = low evening sun, warm; 2 = overcast, cool, soft shadows;
  // 3 = early morning, from the east. Other indices cycle with small variations.
  static Appearance forTime(int index);
};

// How a satellite pixel integrates the world.
//   kSensor (default): like a camera's optics and detector -- the weighted mean over a 3 x 3 px
//     neighbourhood of the pixel centre (separable binomial 1 5 10 10 5 1 on a half-pixel lattice,
//     sigma = 0.56 px), so edges are anti-aliased and the image is band-limited as real imagery is:
//     resampling it (a sub-pixel shift, a reprojection) predicts a render on the new grid.
//   kPoint: the world at the pixel centre only (4x faster, aliased: for scale tests).
enum class Sampling { kSensor, kPoint };

class SatelliteRenderer {
 public:
  SatelliteRenderer(const World& world, const Appearance& appearance, Sampling sampling = Sampling::kSensor);
  ~SatelliteRenderer();
  SatelliteRenderer(const SatelliteRenderer&) = delete;
  SatelliteRenderer& operator=(const SatelliteRenderer&) = delete;

  // The colour at one world point (wpx).
  Rgb shade(Vec2 wpx) const;
  // width x height pixels; pixel (col, row) shows the world around wpx_from_pixel * (col+0.5,
  // row+0.5) (see Sampling; the lattice offsets are in this grid's pixels).
  cv::Mat render(const geo::Affine2& wpx_from_pixel, int width, int height, int threads = 1) const;
  // Into an existing RGB buffer (row stride in bytes).
  void renderInto(const geo::Affine2& wpx_from_pixel, int width, int height, std::uint8_t* rgb, std::size_t stride,
                  int threads = 1) const;

  const World& world() const { return world_; }

 private:
  struct Shadows;
  const World& world_;
  Appearance appearance_;
  Sampling sampling_;
  std::unique_ptr<Shadows> shadows_;
};

struct PanoramaCamera {
  Vec2 position_wpx;
  double height_m = 2.0;
  int width = 2048;   // width = 2 * height; column (c + 0.5) looks at compass bearing
  int height = 1024;  // (c + 0.5) / width * 360 - 180 deg: the centre column looks north
};

struct PinholeCamera {
  Vec2 position_wpx;
  double heading_deg = 0.0;  // compass bearing of the optical axis (0 = north, clockwise)
  double height_m = 2.0;
  int width = 512;
  int height = 384;
  double hfov_deg = 80.0;  // horizontal field of view; square pixels, principal point centred
};

class GroundRenderer {
 public:
  GroundRenderer(const World& world, const Appearance& appearance, double max_distance_m = 300.0);
  cv::Mat renderPanorama(const PanoramaCamera& camera) const;
  cv::Mat renderPinhole(const PinholeCamera& camera) const;

 private:
  template <typename RowOf, typename HeightOf>
  void renderColumn(Vec2 origin, Vec2 dir_wpx, double cam_h, double dist_scale, RowOf row_of, HeightOf height_of,
                    int rows, cv::Mat& img, int col) const;
  const World& world_;
  Appearance appearance_;
  double max_distance_m_;
};

// Writes an RGB image as PNG / JPEG (quality 92) through OpenCV, converting to BGR.
void writeImage(const std::string& path, const cv::Mat& rgb);

}  // namespace cvml::synth
