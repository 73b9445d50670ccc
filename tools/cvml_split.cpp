// cvml-split: reproducible VIGOR splits with manifests, geometry and leakage checks.
#include <cstdio>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/splits/robotcar_split.hpp"
#include "cvml/splits/vigor_split.hpp"
#include "cvml/tools/cli.hpp"

int main(int argc, char** argv) {
  CLI::App app{
      "Reproducible cross-view localization splits.\n\n"
      "Examples:\n"
      "  cvml-split vigor --root VIGOR -o splits/\n"
      "  cvml-split vigor --root VIGOR --compat seed --cities NewYork,Seattle,SanFrancisco,Chicago -o seed_splits/\n"
      "  cvml-split verify splits/manifest.json\n"
      "  cvml-split robotcar --lists Oxford_split/                  # counts + spacing statistics\n"
      "  cvml-split robotcar --traversals synth/robotcar/traversals --role 2015-02-18-08-45-30=train \\\n"
      "      --role 2015-03-03-15-05-47=validation --role 2015-03-21-16-48-20=test -o rc/\n",
      "cvml-split"};
  app.require_subcommand(1);
  app.fallthrough();  // common options may follow the subcommand
  cvml::tools::CommonOptions common;
  cvml::tools::addCommonOptions(app, common, 0);  // one thread: splitting is file-bound

  cvml::splits::VigorSplitOptions vigor;
  auto* v = app.add_subcommand("vigor", "VIGOR same-area, cross-area and tuning splits");
  v->add_option("--root", vigor.root, "VIGOR folder (with splits/<City>/ or <City>/ inside)")->required();
  v->add_option("-o,--output", vigor.output, "Output folder (created; refused if it exists without --overwrite)")
      ->required();
  v->add_option("--cities", vigor.cities,
                "Cities in concatenation order (default NewYork,Seattle,SanFrancisco,Chicago)")
      ->delimiter(',');
  cvml::tools::addEnumOption(*v, "--labels", vigor.labels, cvml::splits::kLabelsNames,
                             "Label files: corrected (*__corrected.txt, per-city m/px) or original (0.114 m/px)");
  cvml::tools::addEnumOption(*v, "--compat", vigor.algorithm, cvml::splits::kValAlgorithmNames,
                             "Validation algorithm: own (cvml PRNG) or seed (sklearn train_test_split, bit-exact)");
  cvml::tools::addEnumOption(*v, "--samples", vigor.samples, cvml::splits::kSampleKindsNames,
                             "Samples listed per part: positives or all (positives + semi-positives)");
  v->add_option("--seed", vigor.seed, "Seed of the validation split (42 = the seed's random_state)")
      ->capture_default_str();
  v->add_option("--val-fraction", vigor.val_fraction, "Validation share of the training panoramas")
      ->capture_default_str();
  v->add_flag("--check-images", vigor.check_images, "Every referenced panorama and satellite image must exist");
  v->add_flag("--lenient", vigor.lenient, "Geometry violations warn instead of failing");
  v->add_flag("--overwrite", vigor.overwrite, "Replace an existing output folder");

  cvml::splits::RobotCarSplitOptions rc;
  std::vector<std::string> rc_roles;
  std::string rc_lists;
  auto* r = app.add_subcommand("robotcar", "RobotCar lists from traversal tracks, or statistics of existing lists");
  r->add_option("--traversals", rc.traversals, "Folder of <date>.csv tracks (timestamp_us,easting,northing,yaw_rad)");
  r->add_option("--role", rc_roles,
                "DATE=training|validation|test (repeat; test roles become test1_j, test2_j, ... in order)");
  r->add_option("--min-spacing", rc.min_spacing_m, "Minimum distance between selected poses, m")->capture_default_str();
  r->add_option("-o,--output", rc.output, "Output folder (with --traversals)");
  r->add_flag("--overwrite", rc.overwrite, "Replace an existing output folder");
  r->add_option("--lists", rc_lists, "Report counts and spacing of the seed-format lists in this folder");

  std::string manifest, root_override;
  auto* ver = app.add_subcommand("verify", "Re-hash and regenerate a split from its manifest; list what differs");
  ver->add_option("manifest", manifest, "OUT/manifest.json")->required();
  ver->add_option("--root", root_override, "Dataset root, when it moved since the split was made");

  return cvml::tools::runTool(app, argc, argv, common, [&] {
    if (*v) {
      const auto result = cvml::splits::runVigorSplit(vigor);
      for (const auto& [setting, parts] : result.manifest["counts"].items()) {
        std::string line = setting + ":";
        for (const auto& [part, c] : parts.items())
          line += " " + part + " " + std::to_string(c["total"].get<std::size_t>());
        cvml::log::info("{}", line);
      }
      cvml::log::info("wrote {}", (vigor.output / "manifest.json").string());
    } else if (*r) {
      if (!rc_lists.empty()) {
        std::printf("%s\n", cvml::splits::robotCarListStats(rc_lists, rc.min_spacing_m).dump(2).c_str());
        return;
      }
      if (rc.traversals.empty() || rc.output.empty())
        throw cvml::Error("split", "robotcar: give --lists DIR, or --traversals DIR with --role and -o");
      for (const auto& t : rc_roles) rc.roles.push_back(cvml::splits::parseRobotCarRole(t));
      const auto m = cvml::splits::runRobotCarSplit(rc);
      for (const auto& [list, travs] : m["counts"].items())
        for (const auto& [date, c] : travs.items())
          cvml::log::info("{}: {} {} of {} poses", list, date, c["selected"].get<std::size_t>(),
                          c["poses"].get<std::size_t>());
      cvml::log::info("wrote {}", (rc.output / "manifest.json").string());
    } else if (*ver) {
      const auto report = cvml::splits::verifySplit(manifest, root_override);
      if (!report.differences.empty()) {
        for (const auto& d : report.differences) std::printf("DIFFERS %s\n", d.c_str());
        throw cvml::Error("split",
                          manifest + ": " + std::to_string(report.differences.size()) + " difference(s) found");
      }
      std::printf("OK %s: inputs, outputs and regeneration match\n", manifest.c_str());
    }
  });
}
