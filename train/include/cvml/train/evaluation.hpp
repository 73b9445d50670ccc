#pragma once
// cvml-eval: a trained run (the paper's network or CVR) on one or more test splits, with the
// paper's metrics (Xia et al., ECCV 2022, Sec. 4.2) for the model, the CVR baseline and
// centre-only, and a report people can read.
//
// Report folder (built in a temporary folder and renamed into place when complete):
//   report.md        the paper-style tables (every number is also a metrics.csv value, same text)
//   metrics.csv      split,subset,method,metric,value
//   per_sample.csv   one row per evaluated sample of the main subset of every split
//   figures/*.png    errors (histogram + CDF), ranking, orientation, heading noise, heat maps of the
//                    best / median / worst cases (gnuplot's pngcairo); figures/src/ holds the data
//                    and gnuplot scripts they were drawn from
//   geotiff/*.tif    (--geotiff, RobotCar) those cases' heat maps on the patch's georeference
//
// Definitions (units: metres; positions in the network's satellite pixels, see eval_stats.hpp):
// - ours: the heat map softmax(logits / T) over the k L x k L cells (cells of 1 / k px,
//   model.output_subpixels = k; k = 1, L x L cells of one pixel, is the paper's); the prediction is
//   its most probable cell's centre; prob@GT its value in the cell holding the camera; confidence
//   its peak value. Every prob@GT of a report (CVR's, centre-only's, uniform's) is that of a cell
//   of this size.
//   T: the run's maximum-likelihood temperature on its validation split (metrics.hpp,
//   TemperatureFit; metrics_epochs.csv's val_temperature of the epoch of the weights, or fitted here
//   on the run's validation split for older runs and weights files), --temperature to override (1:
//   the raw maps). T moves no argmax: errors, orientation classes and the heat maps' modes do not
//   depend on it; prob@GT and the peaks (so the confidence ranking's order) do.
// - CVR: its regressed point; prob@GT from an isotropic Gaussian around it with sigma = the CVR
//   run's validation cvr_sigma_px (metrics_epochs.csv, the epoch of the weights used), discretised
//   on the heat map's cells (eval_stats.hpp: gaussianCellProbability).
// - centre-only: the patch centre (L/2, L/2); prob@GT from a Gaussian at the centre whose sigma is
//   fitted on the evaluated samples themselves (an oracle sigma: the most favourable to it).
// - uniform: prob@GT = 1 / (k L)^2 (the reference of the paper's Table 3).
// - subsets: "positives" (VIGOR's positive satellite image; RobotCar's test grid), "all" (VIGOR:
//   positives + semi-positives), "noise<X>" (VIGOR: panorama shifted by U(-X, X) deg),
//   "orientation" (16 orientations, one softmax over all 16 maps, the class of the highest cell;
//   the true class is the aligned one, heading 0), and across several splits "mean" and "std" of
//   the per-split values (RobotCar's per-traversal Table 2).

#include <filesystem>
#include <string>
#include <vector>

namespace cvml::train {

struct EvalOptions {
  std::filesystem::path run;        // a cvml-train run folder (arch cvml or cvr)
  std::string weights = "best";     // best | last | a state-dict file
  std::filesystem::path cvr_run;    // optional: a CVR run evaluated beside it
  std::vector<std::string> splits;  // VIGOR split files, or RobotCar split names (test1 ...)
  std::filesystem::path output;
  bool overwrite = false;
  bool semi_positives = false;          // VIGOR: also positives + semi-positives
  bool orientation = false;             // the 16-orientation test
  std::vector<double> heading_noise;    // VIGOR: e.g. {5, 10, 15, 20}
  int figure_cases = 1;                 // heat-map figures per best / median / worst (0 = none)
  bool figures = true;                  // the PNG figures (gnuplot); off: tables and CSVs only
  bool geotiff = false;                 // RobotCar: the figure cases' heat maps as GeoTIFFs
  std::size_t max_samples = 0;          // per split and subset, the first n samples (0 = all)
  std::size_t orientation_samples = 0;  // the orientation test's lines / poses (0 = as max_samples)
  double temperature = 0;               // the heat maps' temperature (0: the run's calibrated one)
  int batch_size = 8, workers = 2;
  int threads = 0;  // LibTorch threads (0 = all cores)
  std::string device = "cpu";
  void check() const;
};

struct EvalSummary {
  std::size_t samples = 0;          // of the main subset, all splits
  double median_m = 0, mean_m = 0;  // the evaluated run's, main subset, all splits pooled
  double centre_median_m = 0;
  double sign_test_p = 1;  // one-sided sign test: the run's errors < centre-only's
};

EvalSummary runEvaluation(const EvalOptions& options);

}  // namespace cvml::train
