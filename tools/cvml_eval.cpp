// cvml-eval: the paper's evaluation of a cvml-train run (or the CVR baseline, and centre-only)
// on test splits, with a report (tables, CSVs, figures).
#include <filesystem>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/tools/cli.hpp"
#include "cvml/train/evaluation.hpp"
#include "cvml/train/model.hpp"

using namespace cvml;

int main(int argc, char** argv) {
  CLI::App app{
      "Evaluates a cvml-train run on test splits as the paper does (Xia et al., ECCV 2022): mean/median\n"
      "metres, probability at the ground truth, confidence ranking, orientation, heading noise; the\n"
      "run's heat maps against the CVR baseline and centre-only. Writes REPORT/report.md, metrics.csv,\n"
      "per_sample.csv and figures/*.png.\n\n"
      "Examples:\n"
      "  cvml-eval runs/vigor --split splits/same_area/test.txt -o reports/same_area\n"
      "  cvml-eval runs/vigor --cvr runs/cvr --split splits/same_area/test.txt --semi-positives \\\n"
      "            --orientation --heading-noise 5,10,15,20 -o reports/same_area_full\n"
      "  cvml-eval runs/robotcar --split test1 --split test2 --split test3 --geotiff -o reports/robotcar\n",
      "cvml-eval"};
  tools::CommonOptions common;
  tools::addCommonOptions(app, common, tools::kWithOverwrite);
  train::EvalOptions o;
  app.add_option("run", o.run, "cvml-train run folder (the paper's network or a CVR run)")->required();
  app.add_option("--split", o.splits,
                 "Test split: a VIGOR split file, or a RobotCar split name (repeatable: "
                 "per-split tables and their mean +- std)")
      ->required();
  app.add_option("-o,--output", o.output, "Report folder (refused if it exists, unless --overwrite)")->required();
  app.add_option("--weights", o.weights, "best, last, or a state-dict file")->capture_default_str();
  app.add_option("--cvr", o.cvr_run, "A CVR run (model.arch = cvr) evaluated beside the run");
  app.add_flag("--semi-positives", o.semi_positives, "VIGOR: also positives + semi-positives (4 per panorama)");
  app.add_flag("--orientation", o.orientation,
               "The 16-orientation test (VIGOR: panorama shifts; RobotCar: patch rotations)");
  app.add_option("--heading-noise", o.heading_noise,
                 "VIGOR: localization under heading noise U(-x, x) deg, e.g. 5,10,15,20")
      ->delimiter(',');
  app.add_option("--figure-cases", o.figure_cases, "Heat-map figures of the best, median and worst cases (each)")
      ->capture_default_str();
  bool no_figures = false;
  app.add_flag("--no-figures", no_figures, "Tables and CSVs only (no gnuplot)");
  app.add_flag("--geotiff", o.geotiff,
               "RobotCar: the figure cases' heat maps as GeoTIFFs on the mosaic's georeference");
  app.add_option("--max-samples", o.max_samples, "Evaluate the first n samples of each split (0 = all)")
      ->capture_default_str();
  app.add_option("--orientation-samples", o.orientation_samples,
                 "The orientation test's panoramas / poses (16 passes each; 0 = as --max-samples)")
      ->capture_default_str();
  app.add_option("--temperature", o.temperature,
                 "Heat maps as softmax(logits / T) with this T (default 0: the run's maximum-likelihood T on its "
                 "validation split; 1: the raw maps)")
      ->capture_default_str();
  app.add_option("--batch-size", o.batch_size, "Samples per forward pass")->capture_default_str();
  app.add_option("--workers", o.workers, "Loader worker processes (0 = in this process)")->capture_default_str();
  app.add_option("--device", o.device, "cpu or cuda")->check(CLI::IsMember({"cpu", "cuda"}))->capture_default_str();
  app.add_option("--threads", o.threads, "LibTorch intra-op threads (0 = all cores)")->check(CLI::Range(0, 1024));
  return tools::runTool(app, argc, argv, common, [&] {
    o.overwrite = common.overwrite;
    o.figures = !no_figures;
    log::debug("cvml-eval: {}", train::tuneCpuRuntime());
    const auto r = train::runEvaluation(o);
    log::info(
        "cvml-eval: {} samples: median error {:.3f} m, mean {:.3f} m (centre-only median {:.3f} m; "
        "one-sided sign test p = {:.3g}); report in {}",
        r.samples, r.median_m, r.mean_m, r.centre_median_m, r.sign_test_p, o.output.string());
  });
}
