// cvml-sample: heading-aligned satellite patches at vehicle poses, with exact ground truth.
#include "cvml/common/error.hpp"
#include "cvml/data/sample_job.hpp"
#include "cvml/tools/cli.hpp"

using namespace cvml;

int main(int argc, char** argv) {
  CLI::App app{
      "Cuts heading-aligned satellite patches around camera poses and writes a manifest with the\n"
      "camera's exact pixel and the patch_from_map affine of every patch.\n\n"
      "Examples:\n"
      "  cvml-sample --split robotcar --root Oxford_split --map oxford.tif -o patches/\n"
      "  cvml-sample --split robotcar --root synth/robotcar --map synth/world/satellite.tif --resize 512 -o p/\n"
      "  cvml-sample --poses track.gpx --map oxford.tif --mode test -o gpx_patches/\n"
      "  cvml-sample --poses poses.csv --pose-crs EPSG:27700 --yaw-convention compass --map m.tif -o out/\n"
      "  cvml-sample --split robotcar --root R --map M --mode orientations --splits test1 --dry-run -o o/\n"
      "  cvml-sample --split vigor --root VIGOR --resize 512 -o vigor_512/\n",
      "cvml-sample"};
  tools::CommonOptions common;
  tools::addCommonOptions(app, common, tools::kWithThreads | tools::kWithOverwrite | tools::kWithSeed);
  data::SampleRequest r;
  std::string unit;
  data::SampleMode mode = data::SampleMode::kTrain;
  bool dry_run = false;
  CLI::Option* split_opt =
      tools::addEnumOption(app, "--split", r.source, data::kPoseSplitNames,
                           "Dataset layout: robotcar (the seed's lists + yaw under --root) or vigor "
                           "(per-city manifests of the VIGOR split files under --root)");
  split_opt->default_str("");
  app.add_option("--cities", r.cities, "VIGOR cities (default: all four)")->delimiter(',');
  tools::addEnumOption(app, "--labels", r.labels, data::kVigorLabelsNames, "VIGOR label files: corrected or original");
  app.add_option("--root", r.root, "Folder of the seed's Oxford_split files (with --split robotcar)");
  app.add_option("--splits", r.splits, "Which RobotCar splits (training, validation, test1, test2, test3)")
      ->delimiter(',');
  app.add_option(
      "--poses", r.poses,
      "A pose file instead of --split: .csv (x,y,heading[,ground]) or .gpx (RobotCar lists: --split robotcar --root)");
  app.add_option("--pose-crs", r.pose_crs,
                 "CRS of --poses positions (default: EPSG:4326 for GPX, EPSG:32630 otherwise)");
  tools::addEnumOption(app, "--yaw-convention", r.yaw_convention, data::kYawConventionNames,
                       "Heading convention of a CSV: robotcar, compass, enu");
  app.add_option("--heading-unit", unit, "deg or rad (default: rad for robotcar, deg otherwise)")
      ->check(CLI::IsMember({"deg", "rad"}));
  app.add_option("--map", r.map, "The mosaic (GeoTIFF or any GDAL raster with a georeference); not for --split vigor");
  app.add_option("-o,--output", r.output, "Output folder (refused if it exists, unless --overwrite)")->required();
  CLI::Option* mode_opt =
      tools::addEnumOption(app, "--mode", mode, data::kSampleModeNames,
                           "train (random offsets), test (50%-overlap grid), orientations (16 rotations); "
                           "default: train for training, test otherwise");
  mode_opt->default_str("");
  app.add_option("--size", r.sampler.source_size, "Map pixels spanned by a patch")->capture_default_str();
  app.add_option("--resize", r.resize, "Output patch size in pixels (default: --size)");
  tools::addEnumOption(app, "--edge", r.sampler.edge, data::kEdgePolicyNames,
                       "Patches leaving the map or meeting nodata: error, skip, pad");
  tools::addEnumOption(app, "--offset-dist", r.sampler.offset_distribution, data::kOffsetDistributionNames,
                       "Train offsets: seed (radius ~ U(0, r)) or disc (uniform over the disc)");
  app.add_option("--max-offset", r.sampler.max_offset_px, "Train offset radius, map pixels")->capture_default_str();
  app.add_flag("--dry-run", dry_run, "Sample every patch but write only the manifest (with checksums)");
  return tools::runTool(app, argc, argv, common, [&] {
    const bool has_split = split_opt->count() > 0;
    if (has_split == !r.poses.empty())
      throw Error("sample", "give either --split robotcar|vigor --root DIR or --poses FILE");
    if (!has_split) r.source = data::PoseSource::kPoseFile;
    if (mode_opt->count()) r.mode = mode;
    if (!unit.empty()) r.heading_radians = unit == "rad";
    r.sampler.seed = common.seed;
    r.write_images = !dry_run;
    r.overwrite = common.overwrite;
    r.threads = static_cast<int>(common.threadCount());
    data::runSample(r);
  });
}
