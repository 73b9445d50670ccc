#pragma once
// cvml-eval's figures, drawn by gnuplot (pngcairo) from data files written beside their scripts in
// <figures>/src/, so every figure can be re-drawn or restyled by hand. Internal to cvml::train.

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace cvml::train::figures {

struct Series {
  std::string name;            // legend entry
  std::vector<double> values;  // one per sample
};

// Runs `gnuplot script` (found on PATH) in the folder `cwd`; throws cvml::Error("eval", ...) with gnuplot's first
// error line when it fails or is missing.
void runGnuplot(const std::filesystem::path& script, const std::filesystem::path& cwd);
bool gnuplotAvailable();

// Histogram (left) and empirical CDF (right) of localization errors in metres.
void errorFigure(const std::filesystem::path& png, const std::string& title, const std::vector<Series>& errors);
// Mean and median error of the x % most confident samples, x = percents.
void rankingFigure(const std::filesystem::path& png, const std::string& title, const std::vector<double>& percents,
                   const std::vector<double>& mean_m, const std::vector<double>& median_m, double overall_median_m);
// Orientation error histogram, 22.5 deg classes (counts for 0, 22.5, ..., 180 deg).
void orientationFigure(const std::filesystem::path& png, const std::string& title,
                       const std::vector<std::size_t>& counts);
// Median error against heading noise (deg), one line per method.
void noiseFigure(const std::filesystem::path& png, const std::string& title, const std::vector<double>& noise_deg,
                 const std::vector<Series>& median_m);

struct HeatmapCase {
  std::string title;
  int ground_width = 0, ground_height = 0;
  std::vector<std::uint8_t> ground_rgb;     // ground_height x ground_width x 3
  int size = 0;                             // L
  std::vector<std::uint8_t> satellite_rgb;  // L x L x 3
  int map_subpixels = 1;                    // k: the heat map's cells per satellite pixel and axis
  std::vector<float> log10_prob;            // k L x k L, row-major (empty for CVR-only runs)
  double true_x = 0, true_y = 0;            // satellite pixels (pixel-corner frame)
  double ours_x = -1, ours_y = -1;          // < 0: absent
  double cvr_x = -1, cvr_y = -1;
};
// The ground image beside the satellite patch under the log-probability map, with the true
// position, our argmax and CVR's prediction marked.
void heatmapFigure(const std::filesystem::path& png, const HeatmapCase& c);

}  // namespace cvml::train::figures
