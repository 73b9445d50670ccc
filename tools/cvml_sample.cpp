// cvml-sample: heading-aligned satellite patches at vehicle poses, with exact ground truth.
#include <filesystem>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/data/poses.hpp"
#include "cvml/data/sampler.hpp"
#include "cvml/tools/cli.hpp"

namespace fs = std::filesystem;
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
  std::string split, mode, edge = "error", offset = "seed", format, pose_crs, yaw_conv = "compass", unit;
  fs::path root, map, poses, output;
  std::vector<std::string> splits = {"training", "validation", "test1", "test2", "test3"};
  data::SamplerOptions so;
  int resize = 0;
  bool dry_run = false, manifest_only = false;
  app.add_option("--split", split, "Dataset layout: robotcar (the seed's lists + yaw under --root) or vigor "
                                   "(per-city manifests of the VIGOR split files under --root)")
      ->check(CLI::IsMember({"robotcar", "vigor"}));
  std::vector<std::string> cities;
  std::string labels = "corrected";
  app.add_option("--cities", cities, "VIGOR cities (default: all four)")->delimiter(',');
  app.add_option("--labels", labels, "VIGOR label files: corrected or original")->check(CLI::IsMember({"corrected", "original"}));
  app.add_option("--root", root, "Folder of the seed's Oxford_split files (with --split robotcar)");
  app.add_option("--splits", splits, "Which RobotCar splits (training, validation, test1, test2, test3)")->delimiter(',');
  app.add_option("--poses", poses, "A pose file instead of --split: .csv (x,y,heading[,ground]) or .gpx (RobotCar lists: --split robotcar --root)");
  app.add_option("--pose-crs", pose_crs, "CRS of --poses positions (default: EPSG:4326 for GPX, EPSG:32630 otherwise)");
  app.add_option("--yaw-convention", yaw_conv, "Heading convention of a CSV: robotcar, compass, enu")
      ->check(CLI::IsMember({"robotcar", "compass", "enu"}))->capture_default_str();
  app.add_option("--heading-unit", unit, "deg or rad (default: rad for robotcar, deg otherwise)")->check(CLI::IsMember({"deg", "rad"}));
  app.add_option("--map", map, "The mosaic (GeoTIFF or any GDAL raster with a georeference); not for --split vigor");
  app.add_option("-o,--output", output, "Output folder (refused if it exists, unless --overwrite)")->required();
  app.add_option("--mode", mode, "train (random offsets), test (50%-overlap grid), orientations (16 rotations); "
                                 "default: train for training, test otherwise")
      ->check(CLI::IsMember({"train", "test", "orientations"}));
  app.add_option("--size", so.source_size, "Map pixels spanned by a patch")->capture_default_str();
  app.add_option("--resize", resize, "Output patch size in pixels (default: --size)");
  app.add_option("--edge", edge, "Patches leaving the map or meeting nodata: error, skip, pad")
      ->check(CLI::IsMember({"error", "skip", "pad"}))->capture_default_str();
  app.add_option("--offset-dist", offset, "Train offsets: seed (radius ~ U(0, r)) or disc (uniform over the disc)")
      ->check(CLI::IsMember({"seed", "disc"}))->capture_default_str();
  app.add_option("--max-offset", so.max_offset_px, "Train offset radius, map pixels")->capture_default_str();
  app.add_flag("--dry-run", dry_run, "Sample every patch but write only the manifest (with checksums)");
  app.add_flag("--manifest-only", manifest_only, "Same as --dry-run");
  return tools::runTool(app, argc, argv, common, [&] {
    so.patch_size = resize > 0 ? resize : so.source_size;
    so.edge = edge == "skip" ? data::EdgePolicy::kSkip : edge == "pad" ? data::EdgePolicy::kPad : data::EdgePolicy::kError;
    so.offset_distribution = offset == "disc" ? data::OffsetDistribution::kDisc : data::OffsetDistribution::kSeed;
    so.seed = common.seed;
    so.check();
    if (split.empty() == poses.empty()) throw Error("sample", "give either --split robotcar|vigor --root DIR or --poses FILE");
    if (split == "vigor") {
      if (root.empty()) throw Error("sample", "--split vigor needs --root");
      data::VigorSampleJob vj;
      vj.root = root;
      vj.output_dir = output;
      vj.cities = cities;
      vj.corrected = labels == "corrected";
      vj.resize = resize;
      vj.write_images = !(dry_run || manifest_only);
      vj.overwrite = common.overwrite;
      vj.threads = static_cast<int>(common.threadCount());
      const std::size_t n = data::runVigorSampleJob(vj);
      log::info("sample: vigor: {} panorama-satellite pairs", n);
      return;
    }
    if (map.empty()) throw Error("sample", "--map is required");
    AtomicDirectory out(output, common.overwrite, "sample");
    const auto modeOf = [&](const std::string& s) {
      const std::string m = !mode.empty() ? mode : (s == "training" ? "train" : "test");
      return m == "train" ? data::SampleMode::kTrain : m == "test" ? data::SampleMode::kTest : data::SampleMode::kOrientations;
    };
    const auto run = [&](std::vector<data::Pose> p, const geo::Crs& crs, const std::string& name, const fs::path& dir) {
      data::SampleJob job;
      job.poses = std::move(p);
      job.pose_crs = crs;
      job.map = map;
      job.output_dir = dir;
      job.sampler = so;
      job.sampler.mode = modeOf(name);
      job.write_images = !(dry_run || manifest_only);
      job.threads = static_cast<int>(common.threadCount());
      job.label = "sample " + name;
      const auto r = data::runSampleJob(job);
      log::info("sample: {}: {} patches from {} poses ({} skipped, {} padded)", name, r.patches, r.poses, r.skipped, r.padded);
    };
    if (!split.empty()) {
      if (root.empty()) throw Error("sample", "--split robotcar needs --root");
      for (const auto& s : splits) run(data::readRobotCarSplitPoses(root, s), geo::Crs::fromEpsg(32630), s, out.tempPath() / s);
    } else {
      std::vector<data::Pose> p;
      std::string crs = pose_crs;
      const std::string ext = poses.extension().string();
      if (ext == ".gpx") {
        p = data::readGpxPoses(poses);
        if (crs.empty()) crs = "EPSG:4326";
      } else if (ext == ".csv") {
        const auto conv = data::parseYawConvention(yaw_conv);
        p = data::readCsvPoses(poses, conv, unit.empty() ? conv == data::YawConvention::kRobotCar : unit == "rad");
      } else {
        throw Error("sample", poses.string() + ": pose files must be .csv or .gpx (use --split robotcar for lists)");
      }
      if (crs.empty()) crs = "EPSG:32630";
      run(std::move(p), geo::Crs::fromUserInput(crs), poses.stem().string(), out.tempPath() / poses.stem().string());
    }
    out.commit();
  });
}
