#pragma once
// cvml-synth's output tree: every input the other tools take, in the real datasets' own formats,
// plus the truth. Layout (OUT = SynthOptions::output):
//
//   OUT/world/satellite.tif     the world's satellite render, EPSG:3857, zoom-20 resolution, tiled
//   OUT/world/world.json        anchor, CRS, resolution, bounds, every object (truth)
//   OUT/tiles/<scheme>/...      raw tiles + truth.csv (each tile's exact content geotransform)
//     utm-en:  <E>_<N>.png, 600x600 Web Mercator images centred on a UTM grid (the seed's tiles)
//     static:  satellite_<lat>_<lon>.png, 640x640 (x scale) Static-Maps images with a logo strip
//     xyz:     20/<x>/<y>.png, 256x256 slippy-map tiles
//     geotiff: <E>_<N>.tif, GeoTIFF tiles on a UTM grid (UTM pixels)
//   OUT/robotcar/               the seed's Oxford_split layout: training.txt, validation.txt,
//                               test{1,2,3}_j.txt, lookup_*.txt, *_yaw.npy,
//                               <date>/ground/<E>_<N>.png, traversals/<date>.csv (every ~1 m pose
//                               before thinning)
//   OUT/vigor/                  VIGOR's layout: <City>/panorama/, <City>/satellite/, splits/<City>/
//                               (plain and __corrected names, same exact labels),
//                               truth/<City>.json
//   OUT/manifest.json           the common report (cvml/common/report.hpp): options, counts, every
//                               file under outputs with its sha256
//
// truth.csv: file,crs,width,height,gt0,gt1,gt2,gt3,gt4,gt5,shift_x_px,shift_y_px
//   gt = the georeference of the tile's actual content (GDAL order, pixel-corner convention);
//   shift = the --misregister offset: tile pixel p shows what the name's nominal georeference puts
//   at p + shift (so nominal = gt translated by -shift pixels).

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "cvml/common/enum_names.hpp"
#include "cvml/geo/web_mercator.hpp"
#include "cvml/synth/render.hpp"
#include "cvml/synth/world.hpp"

namespace cvml::synth {

// The presets: small (seconds; a 360 m square world), medium (1 km), oxford (the seed's RobotCar
// map area, UTM 30U 619200-621000 E, 5734400-5736400 N).
enum class SynthSize { kSmall, kMedium, kOxford };
inline constexpr EnumNames<SynthSize, 3> kSynthSizeNames{
    {{"small", SynthSize::kSmall}, {"medium", SynthSize::kMedium}, {"oxford", SynthSize::kOxford}}};

struct SynthOptions {
  std::filesystem::path output;  // output folder (created atomically)
  bool overwrite = false;
  std::uint64_t seed = 1;
  SynthSize size = SynthSize::kSmall;
  geo::LatLon anchor{51.7566, -1.2599};  // world centre (ignored by --size oxford)
  std::vector<std::string> parts = {"world", "tiles", "robotcar", "vigor"};
  std::vector<std::string> schemes = {"utm-en", "static", "xyz", "geotiff"};
  double misregister_px = 0.0;                // sigma of each tile's content shift, px (0 = none)
  double utm_step_m = 0.0;                    // utm-en grid step, m (0 = the size's default)
  int static_scale = 1;                       // 1 or 2 (scale=2 doubles the pixels, same ground)
  int logo_px = 22;                           // height of the provider logo strip at the bottom of static tiles
  int satellite_time = 0;                     // Appearance::forTime index of satellite renders
  bool point_sampling = false;                // satellite renders: Sampling::kPoint (fast, aliased) instead of kSensor
  int pinhole_width = 0, pinhole_height = 0;  // RobotCar ground images, px (0 = the size's default)
  double hfov_deg = 0.0;                      // their horizontal field of view, deg (0 = default, 80)
  int panorama_width = 0;                     // VIGOR panoramas, px; height = width / 2 (0 = default)
  std::vector<std::string> vigor_cities = {"NewYork", "Seattle", "SanFrancisco", "Chicago"};
  int vigor_panoramas = 0;    // panoramas per VIGOR city (0 = the size's default: 24 small, 150 otherwise)
  double vigor_area_m = 0.0;  // side of each VIGOR city's square world, m (0 = the size's default:
                              // 200 small, 400 otherwise; grows by itself to hold vigor_panoramas)
  int threads = 1;
  void check() const;  // throws cvml::Error("synth", ...)
};

struct SynthSummary {
  std::size_t files = 0;
  std::size_t tiles = 0, robotcar_images = 0, panoramas = 0, vigor_satellites = 0;
};

SynthSummary writeSynthDataset(const SynthOptions& options);

// The options of the main world that writeSynthDataset renders (for re-rendering the truth).
WorldOptions mainWorldOptions(const SynthOptions& options);
// ... and the sampling of its satellite renders.
Sampling satelliteSampling(const SynthOptions& options);

}  // namespace cvml::synth
