// cvml-synth: a synthetic cross-view world with known truth, written in the real datasets' formats.
#include "cvml/common/log.hpp"
#include "cvml/synth/dataset.hpp"
#include "cvml/tools/cli.hpp"

int main(int argc, char** argv) {
  CLI::App app{
      "Writes a procedural city with known truth: the satellite world render, raw satellite tiles\n"
      "(utm-en, static, xyz, geotiff), a RobotCar-style tree and a VIGOR-style tree.\n\n"
      "Examples:\n"
      "  cvml-synth -o synth/                      # small (the demo and the tests), seed 1\n"
      "  cvml-synth -o synth/ --seed 7 --misregister 3 --parts tiles --schemes utm-en\n"
      "  cvml-synth -o oxford/ --size oxford --parts world,tiles,robotcar --threads 8\n"
      "  cvml-synth -o learn/ --parts vigor --vigor-cities NewYork --vigor-panoramas 5000 --panorama-width 256\n",
      "cvml-synth"};
  cvml::tools::CommonOptions common;
  common.seed = 1;
  cvml::tools::addCommonOptions(app, common,
                                cvml::tools::kWithThreads | cvml::tools::kWithOverwrite | cvml::tools::kWithSeed);
  cvml::synth::SynthOptions o;
  double lat = o.anchor.lat_deg, lon = o.anchor.lon_deg;
  app.add_option("-o,--output", o.output, "Output folder (refused if it exists, unless --overwrite)")->required();
  cvml::tools::addEnumOption(app, "--size", o.size, cvml::synth::kSynthSizeNames,
                             "small (seconds), medium, or oxford (the seed's map area, UTM 30U "
                             "619200-621000 E, 5734400-5736400 N)");
  app.add_option("--lat", lat, "World centre latitude, deg (not for --size oxford)")->capture_default_str();
  app.add_option("--lon", lon, "World centre longitude, deg")->capture_default_str();
  app.add_option("--parts", o.parts, "What to write: world, tiles, robotcar, vigor")->delimiter(',');
  app.add_option("--schemes", o.schemes, "Tile schemes: utm-en, static, xyz, geotiff")->delimiter(',');
  app.add_option("--misregister", o.misregister_px,
                 "Sigma (px) of a random shift of each tile's content, recorded in truth.csv")
      ->capture_default_str();
  app.add_option("--utm-step", o.utm_step_m, "utm-en tile grid step, m (0 = the size's default)")
      ->capture_default_str();
  app.add_option("--static-scale", o.static_scale, "Static-Maps scale (1 or 2)")->capture_default_str();
  app.add_option("--logo-px", o.logo_px, "Logo strip height at the bottom of static tiles, px at scale 1")
      ->capture_default_str();
  app.add_flag("--point-sampling", o.point_sampling,
               "Satellite pixels sample the world at their centres only: 4x faster, aliased (default: a sensor's "
               "anti-aliased integration)");
  app.add_option("--satellite-time", o.satellite_time, "Appearance preset of satellite renders (sun, colour balance)")
      ->capture_default_str();
  app.add_option("--vigor-cities", o.vigor_cities, "VIGOR cities to synthesise")->delimiter(',');
  app.add_option("--vigor-panoramas", o.vigor_panoramas,
                 "Panoramas per VIGOR city (default 24 small, 150 otherwise); the city's area grows to hold them "
                 "at the default density unless --vigor-area is given");
  app.add_option("--vigor-area", o.vigor_area_m,
                 "Side of each VIGOR city's square area, m (default 200 small, 400 otherwise)");
  std::vector<int> ground_size;
  app.add_option("--ground-size", ground_size,
                 "RobotCar ground images W H, px (default 384 288 small, 512 384 otherwise)")
      ->expected(2);
  app.add_option("--hfov", o.hfov_deg, "RobotCar camera horizontal field of view, deg (default 80)");
  app.add_option("--panorama-width", o.panorama_width,
                 "VIGOR panorama width, px (height = width / 2; default 1024 small, 2048 otherwise)");
  return cvml::tools::runTool(app, argc, argv, common, [&] {
    o.anchor = {lat, lon};
    if (ground_size.size() == 2) {
      o.pinhole_width = ground_size[0];
      o.pinhole_height = ground_size[1];
    }
    o.seed = common.seed;
    o.threads = static_cast<int>(common.threadCount());
    o.overwrite = common.overwrite;
    const auto s = cvml::synth::writeSynthDataset(o);
    cvml::log::info(
        "synth: wrote {} files ({} tiles, {} RobotCar images, {} panoramas, {} VIGOR satellite images) to {}", s.files,
        s.tiles, s.robotcar_images, s.panoramas, s.vigor_satellites, o.output.string());
  });
}
