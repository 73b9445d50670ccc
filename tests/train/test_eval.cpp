// cvml-eval: the statistics on hand-made values with known answers, and the tool end to end on a
// tiny synthetic run (report files, figures, numbers that agree, bad input).
#include <gdal_priv.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <regex>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/poses.hpp"
#include "cvml/data/vigor.hpp"
#include "cvml/geo/crs.hpp"
#include "cvml/loader/datasets.hpp"
#include "cvml/train/config.hpp"
#include "cvml/train/data.hpp"
#include "cvml/train/eval_stats.hpp"
#include "cvml/train/metrics.hpp"
#include "cvml/train/model.hpp"
#include "cvml/train/weights.hpp"
#include "test_support.hpp"
#include "torch_catch.hpp"

namespace fs = std::filesystem;
using namespace cvml;
using namespace cvml::train;

TEST_CASE("eval: summary statistics", "[eval]") {
  const Summary s = summarize({4, 1, 3, 2});
  CHECK(s.n == 4);
  CHECK(s.mean == Approx(2.5));
  CHECK(s.median == Approx(2.5));
  CHECK(s.std == Approx(std::sqrt(1.25)));
  CHECK(summarize({5, 1, 9}).median == 5);
  CHECK(std::isnan(summarize({}).mean));
}

TEST_CASE("eval: the share of samples within a radius", "[eval]") {
  const std::vector<double> e = {0.5, 1.0, 1.5, 4.0, 5.0, 7.5, 12.0, 30.0};
  CHECK(shareWithin(e, 1) == 2.0 / 8);  // exactly 1 m counts as within
  CHECK(shareWithin(e, 5) == 5.0 / 8);
  CHECK(shareWithin(e, 10) == 6.0 / 8);
  CHECK(shareWithin(e, 0) == 0);
  CHECK(shareWithin(e, 100) == 1);
  CHECK(shareWithin({1.0, std::nan("")}, 5) == 0.5);  // a NaN error is not within any radius
  CHECK(std::isnan(shareWithin({}, 1)));
  CHECK_THROWS_WITH(shareWithin(e, -1), Catch::Contains("radius must be >= 0"));
  CHECK_THROWS_AS(shareWithin(e, std::nan("")), Error);
}

TEST_CASE("eval: the confidence ranking keeps the most confident samples", "[eval]") {
  // Confidence 10..1 with errors 1..10: the top x % are the x/10 smallest errors.
  std::vector<double> err, conf;
  for (int i = 0; i < 10; ++i) {
    err.push_back(i + 1);
    conf.push_back(10 - i);
  }
  const auto curve = rankingCurve(err, conf, {100, 50, 30, 10, 25});
  CHECK(curve[0].errors.n == 10);
  CHECK(curve[0].errors.median == Approx(5.5));
  CHECK(curve[1].errors.n == 5);
  CHECK(curve[1].errors.mean == Approx(3.0));
  CHECK(curve[2].errors.n == 3);
  CHECK(curve[2].errors.median == Approx(2.0));
  CHECK(curve[3].errors.n == 1);
  CHECK(curve[3].errors.mean == Approx(1.0));
  CHECK(curve[4].errors.n == 3);  // ceil(2.5)
  // A reversed confidence keeps the worst instead.
  std::vector<double> rev(conf.rbegin(), conf.rend());
  CHECK(rankingCurve(err, rev, {10})[0].errors.mean == Approx(10.0));
  CHECK_THROWS_AS(rankingCurve(err, conf, {0}), Error);
  CHECK_THROWS_AS(rankingCurve(err, {1, 2}, {50}), Error);
}

TEST_CASE("eval: the Gaussian's cell probability against a numeric integral", "[eval]") {
  const int L = 16;
  const double mx = 6.3, my = 9.8, sigma = 2.5;
  // Midpoint rule on a fine grid over the whole map.
  const int sub = 40;
  std::vector<double> cell(L * L, 0.0);
  double total = 0;
  for (int i = 0; i < L * sub; ++i)
    for (int j = 0; j < L * sub; ++j) {
      const double x = (j + 0.5) / sub, y = (i + 0.5) / sub;
      const double v = std::exp(-((x - mx) * (x - mx) + (y - my) * (y - my)) / (2 * sigma * sigma));
      cell[(i / sub) * L + j / sub] += v;
      total += v;
    }
  double sum = 0;
  for (int r = 0; r < L; ++r)
    for (int c = 0; c < L; ++c) {
      const double p = gaussianCellProbability(mx, my, sigma, c + 0.5, r + 0.5, L);
      CHECK(p == Approx(cell[r * L + c] / total).margin(2e-6));
      sum += p;
    }
  CHECK(sum == Approx(1.0));
  // Any point of a cell gives that cell; a tiny sigma puts everything in the mean's cell.
  CHECK(gaussianCellProbability(mx, my, sigma, 6.01, 9.99, L) == gaussianCellProbability(mx, my, sigma, 6.99, 9.0, L));
  CHECK(gaussianCellProbability(6.5, 9.5, 1e-3, 6.2, 9.7, L) == Approx(1.0));
  CHECK(gaussianCellProbability(6.5, 9.5, 1e-3, 7.2, 9.7, L) == Approx(0.0).margin(1e-12));
  // Outside the map: no cell, probability 0.
  CHECK(gaussianCellProbability(mx, my, sigma, -0.5, 3, L) == 0.0);
  CHECK(gaussianCellProbability(mx, my, sigma, 3, L, L) == 0.0);
  CHECK_THROWS_AS(gaussianCellProbability(mx, my, 0, 3, 3, L), Error);
}

TEST_CASE("eval: the isotropic sigma, orientation errors, histogram", "[eval]") {
  CHECK(isotropicSigma({3, -3}, {4, 0}) == Approx(std::sqrt((25.0 + 9.0) / 4)));
  CHECK(classAngleError(0, 0) == 0);
  CHECK(classAngleError(1, 0) == Approx(22.5));
  CHECK(classAngleError(15, 0) == Approx(22.5));
  CHECK(classAngleError(8, 0) == Approx(180));
  CHECK(classAngleError(3, 13) == Approx(6 * 22.5));
  const auto h = histogram({0, 0.5, 1, 2.9, 3, -1, 7}, 0, 3, 3);
  CHECK(h == std::vector<std::size_t>{3, 1, 3});
}

TEST_CASE("eval: the one-sided sign test against the binomial", "[eval]") {
  // 10 pairs, 8 wins: P(S >= 8) = (C(10,8) + C(10,9) + C(10,10)) / 1024 = 56 / 1024; one tie dropped.
  std::vector<double> a = {1, 1, 1, 1, 1, 1, 1, 1, 3, 3, 2}, b = {2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2};
  const SignTest t = signTest(a, b);
  CHECK(t.n == 10);
  CHECK(t.wins == 8);
  CHECK(t.p_value == Approx(56.0 / 1024));
  CHECK(signTest(b, b).p_value == 1.0);
  // 2000 pairs, 1100 wins: far in the tail (normal approximation z = 4.47, p ~ 4e-6).
  std::vector<double> x(2000, 1.0), y(2000, 1.0);
  for (int i = 0; i < 2000; ++i) y[i] = i < 1100 ? 2.0 : 0.0;
  const double p = signTest(x, y).p_value;
  CHECK(p < 1e-5);
  CHECK(p > 1e-7);
}

TEST_CASE("eval: heat-map metrics on a Gaussian map of known sigma and a two-mode map", "[eval]") {
  // The discretised Gaussian (sigma 3 px around (20.5, 11.5)) as a 32 x 32 heat map: its mode is
  // the mean's cell and its probability at any cell is gaussianCellProbability's.
  const int L = 32;
  at::Tensor g = at::zeros({1, L, L}, at::kDouble);
  for (int r = 0; r < L; ++r)
    for (int c = 0; c < L; ++c) g[0][r][c] = gaussianCellProbability(20.5, 11.5, 3.0, c + 0.5, r + 0.5, L);
  const at::Tensor truth = at::tensor({23.2, 15.9}, at::kDouble).reshape({1, 2});
  const LocalizationMetrics m = localizationMetrics(g, truth, at::tensor({0.5}, at::kDouble));
  CHECK(m.error_m[0] == Approx(std::hypot(23.2 - 20.5, 15.9 - 11.5) * 0.5));
  CHECK(m.prob_at_gt[0] == Approx(gaussianCellProbability(20.5, 11.5, 3.0, 23.2, 15.9, L)));
  // Two modes, 0.6 at (row 3, col 4) and 0.4 at (row 28, col 30): the higher one is the prediction
  // even for a truth beside the lower.
  at::Tensor two = at::zeros({1, L, L}, at::kDouble);
  two[0][3][4] = 0.6;
  two[0][28][30] = 0.4;
  const LocalizationMetrics t =
      localizationMetrics(two, at::tensor({30.5, 28.5}, at::kDouble).reshape({1, 2}), at::tensor({1.0}, at::kDouble));
  CHECK(t.error_m[0] == Approx(std::hypot(26.0, 25.0)));
  CHECK(t.prob_at_gt[0] == Approx(0.4));
}

TEST_CASE("eval: per-city metres per pixel at the network's resolution", "[eval]") {
  // A one-line split per city: the loader's mpp = the city's corrected m/px at 640 px * 640 / S,
  // so one pixel of error at S = 128 is 5 pixels at 640.
  const fs::path v = test::synthSmall() / "vigor";
  const auto lines = data::readVigorSplitFile(v / "splits/NewYork/same_area_balanced_test__corrected.txt");
  for (const char* city : {"NewYork", "Seattle", "SanFrancisco", "Chicago"}) {
    loader::VigorDatasetOptions o;
    o.root = v;
    o.split = v / "splits" / city / "same_area_balanced_test__corrected.txt";
    o.city = city;
    o.satellite_size = 128;
    o.pano_width = 128;
    o.pano_height = 64;
    o.format.storage = loader::Storage::kUInt8;
    loader::VigorDataset d(o);
    const auto fields = d.fields();
    std::vector<std::vector<std::uint8_t>> buf;
    loader::SampleOut out;
    for (const auto& f : fields) {
      buf.emplace_back(f.bytes());
      out.field.push_back(buf.back().data());
    }
    loader::SampleContext ctx;
    d.sample(ctx, out);
    std::size_t mpp_field = 0;
    while (fields[mpp_field].name != "mpp") ++mpp_field;
    const float mpp = *reinterpret_cast<const float*>(buf[mpp_field].data());
    CHECK(mpp == Approx(data::findVigorCity(city)->metres_per_pixel * 5.0).epsilon(1e-6));
  }
  (void)lines;
}

// ---------------------------------------------------------------- the tool

namespace {

// A CPU-sized run on the synthetic New York panoramas (as test_trainer's) on a private copy of the
// VIGOR folder (so one image can be damaged later).
// extra_model: more [model] lines.
void writeConfig(const fs::path& path, const fs::path& root, const std::string& arch,
                 const std::string& extra_model = "") {
  const fs::path v = test::synthSmall() / "vigor";
  std::ofstream(path) << "[data]\n"
                      << "dataset = \"vigor\"\nroot = \"" << fs::absolute(root).string() << "\"\n"
                      << "train = \"" << (v / "splits/NewYork/pano_label_balanced__corrected.txt").string() << "\"\n"
                      << "val = \"" << (v / "splits/NewYork/same_area_balanced_test__corrected.txt").string() << "\"\n"
                      << "city = \"NewYork\"\nground_width = 128\nground_height = 64\nworkers = 1\n"
                      << "[model]\narch = \"" << arch
                      << "\"\nsatellite_size = 128\ncells = 4\nwidth = 0.0625\ndecoder_floor = 8\n"
                      << extra_model << "[train]\nepochs = 2\nbatch_size = 4\nlr = 1e-4\nseed = 7\nthreads = 1\n";
}

std::string tool(const std::string& name, const std::string& args) {
  return (test::toolsDir() / name).string() + " --quiet " + args;
}

std::vector<std::vector<std::string>> readCsv(const fs::path& p) {
  std::vector<std::vector<std::string>> rows;
  for (const auto& l : readLines(p, "test")) rows.push_back(cvml::parseCsvRecord(l, "test", "csv"));
  return rows;
}

// The row of a markdown table whose first cell is `first`, after the heading containing `heading`.
std::vector<std::string> mdRow(const std::string& md, const std::string& heading, const std::string& first) {
  const auto at = md.find(heading);
  REQUIRE(at != std::string::npos);
  const auto row = md.find("\n| " + first + " |", at);
  REQUIRE(row != std::string::npos);
  const std::string line = md.substr(row + 1, md.find('\n', row + 1) - row - 1);
  std::vector<std::string> cells;
  for (auto c : split(line, '|')) cells.emplace_back(trim(c));
  return std::vector<std::string>(cells.begin() + 2, cells.end() - 1);  // after the first cell
}

struct Runs {
  // ours_model: more [model] lines for the heat-map run.
  explicit Runs(const std::string& ours_model = "") {
    const fs::path src = test::synthSmall() / "vigor";
    fs::create_directories("vigor/NewYork");
    fs::create_directory_symlink(src / "NewYork" / "satellite", "vigor/NewYork/satellite");
    fs::copy(src / "NewYork" / "panorama", "vigor/NewYork/panorama");
    writeConfig("ours.toml", "vigor", "cvml", ours_model);
    writeConfig("cvr.toml", "vigor", "cvr");
    auto r = test::runCommand(tool("cvml-train", "--config ours.toml -o ours"));
    REQUIRE(r.exit_code == 0);
    r = test::runCommand(tool("cvml-train", "--config cvr.toml -o cvr"));
    REQUIRE(r.exit_code == 0);
  }
  const fs::path test_split = test::synthSmall() / "vigor" / "splits/NewYork/same_area_balanced_test__corrected.txt";
};

}  // namespace

TEST_CASE("eval: cvml-eval writes a report whose numbers, files and figures agree", "[eval][tool]") {
  const Runs runs;
  const auto r = test::runCommand(tool("cvml-eval", "ours --cvr cvr --split '" + runs.test_split.string() +
                                                        "' --semi-positives --orientation --heading-noise 10 "
                                                        "--workers 1 --threads 1 -o report"));
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  for (const char* f : {"report.md", "metrics.csv", "per_sample.csv"})
    CHECK(fs::is_regular_file(fs::path("report") / f));

  // metrics.csv: split,subset,method,metric,value.
  std::map<std::string, std::string> metric;
  const auto rows = readCsv("report/metrics.csv");
  REQUIRE(rows.at(0) == std::vector<std::string>{"split", "subset", "method", "metric", "value"});
  std::string split;
  for (std::size_t i = 1; i < rows.size(); ++i) {
    split = rows[i][0];
    metric[rows[i][0] + "|" + rows[i][1] + "|" + rows[i][2] + "|" + rows[i][3]] = rows[i][4];
  }
  const auto m = [&](const std::string& subset, const std::string& method, const std::string& name) {
    const auto it = metric.find(split + "|" + subset + "|" + method + "|" + name);
    REQUIRE(it != metric.end());
    return it->second;
  };
  const auto lines = data::readVigorSplitFile(runs.test_split);
  CHECK(m("positives", "ours", "samples") == std::to_string(lines.size()));
  CHECK(m("all", "ours", "samples") == std::to_string(4 * lines.size()));
  CHECK(m("orientation", "ours", "samples") == std::to_string(lines.size()));
  CHECK(m("positives", "uniform", "prob_gt") == "6.10352e-05");  // 1 / 128^2

  // report.md's tables hold exactly those strings.
  const std::string md = readFile("report/report.md", "test");
  for (const auto& [title, method] :
       std::vector<std::pair<std::string, std::string>>{{"ours", "ours"}, {"CVR", "cvr"}, {"centre-only", "centre"}}) {
    const auto cells = mdRow(md, "### Positives", title);
    REQUIRE(cells.size() == 7);
    CHECK(cells[0] == m("positives", method, "mean_m"));
    CHECK(cells[1] == m("positives", method, "median_m"));
    CHECK(cells[2] == m("positives", method, "mean_prob_gt"));
    CHECK(cells[3] == m("positives", method, "median_prob_gt"));
    CHECK(cells[4] == m("positives", method, "within_1m"));
    CHECK(cells[5] == m("positives", method, "within_5m"));
    CHECK(cells[6] == m("positives", method, "within_10m"));
    const auto all = mdRow(md, "### Positives + semi-positives", title);
    CHECK(all[1] == m("all", method, "median_m"));
  }
  CHECK(mdRow(md, "### Confidence ranking", "10")[1] == m("positives", "ours", "top10_median_m"));
  CHECK(mdRow(md, "### Heading noise", "±10")[0] == m("noise10", "ours", "median_m"));
  CHECK(mdRow(md, "### Orientation", std::to_string(lines.size()))[0] == m("orientation", "ours", "accuracy"));

  // per_sample.csv: one row per positive, and its mean error is the table's.
  const auto ps = readCsv("report/per_sample.csv");
  REQUIRE(ps.size() == lines.size() + 1);
  const auto col = static_cast<std::size_t>(std::find(ps[0].begin(), ps[0].end(), "ours_error_m") - ps[0].begin());
  const auto ccol = static_cast<std::size_t>(std::find(ps[0].begin(), ps[0].end(), "centre_error_m") - ps[0].begin());
  const auto tx = static_cast<std::size_t>(std::find(ps[0].begin(), ps[0].end(), "true_x") - ps[0].begin());
  const auto mpp = static_cast<std::size_t>(std::find(ps[0].begin(), ps[0].end(), "mpp") - ps[0].begin());
  double sum = 0, within5 = 0;
  for (std::size_t i = 1; i < ps.size(); ++i) {
    sum += std::stod(ps[i][col]);
    within5 += std::stod(ps[i][col]) <= 5;
    // centre-only's error is the truth's distance from (64, 64), in metres.
    const double dx = std::stod(ps[i][tx]) - 64, dy = std::stod(ps[i][tx + 1]) - 64;
    CHECK(std::stod(ps[i][ccol]) == Approx(std::hypot(dx, dy) * std::stod(ps[i][mpp])).epsilon(1e-5));
  }
  CHECK(sum / lines.size() == Approx(std::stod(m("positives", "ours", "mean_m"))).epsilon(1e-5));
  CHECK(within5 / lines.size() == Approx(std::stod(m("positives", "ours", "within_5m"))).epsilon(1e-5));

  // Figures: valid PNGs of the expected size with more than a blank page in them.
  const std::map<std::string, cv::Size> expected = {{"errors_", {1200, 480}},
                                                    {"ranking_", {720, 480}},
                                                    {"orientation_", {720, 480}},
                                                    {"noise_", {720, 480}},
                                                    {"heatmap_", {1500, 640}}};
  std::map<std::string, int> seen;
  for (const auto& e : fs::directory_iterator("report/figures")) {
    if (e.path().extension() != ".png") continue;
    const std::string name = e.path().filename().string();
    const auto kind =
        std::find_if(expected.begin(), expected.end(), [&](const auto& k) { return startsWith(name, k.first); });
    REQUIRE(kind != expected.end());
    ++seen[kind->first];
    const cv::Mat img = cv::imread(e.path().string(), cv::IMREAD_COLOR);
    REQUIRE(!img.empty());
    CHECK(img.size() == kind->second);
    cv::Scalar mean, stddev;
    cv::meanStdDev(img, mean, stddev);
    CHECK(stddev[0] > 10);  // lines, text and images on a white page
    CHECK(md.find("figures/" + name) != std::string::npos);
  }
  CHECK(seen["errors_"] == 1);
  CHECK(seen["ranking_"] == 1);
  CHECK(seen["orientation_"] == 1);
  CHECK(seen["noise_"] == 1);
  // The heat maps' temperature is the one cvml-train fitted on the validation of the best epoch
  // (the lowest validation mean error), and report.md says so.
  {
    const auto ep = readCsv("ours/metrics_epochs.csv");
    const auto vm = static_cast<std::size_t>(std::find(ep[0].begin(), ep[0].end(), "val_mean_m") - ep[0].begin());
    const auto vt = static_cast<std::size_t>(std::find(ep[0].begin(), ep[0].end(), "val_temperature") - ep[0].begin());
    REQUIRE(vt < ep[0].size());
    std::size_t best = 1;
    for (std::size_t i = 2; i < ep.size(); ++i)
      if (std::stod(ep[i][vm]) < std::stod(ep[best][vm])) best = i;
    const double t = std::stod(m("positives", "ours", "temperature"));
    CHECK(t == Approx(std::stod(ep[best][vt])).epsilon(1e-5));
    CHECK(t > 0);
    CHECK(md.find("T = " + m("positives", "ours", "temperature") + " (the run's maximum-likelihood temperature") !=
          std::string::npos);
  }
  // The raw maps (--temperature 1): the same errors; on this split, which is also the run's
  // validation split, the calibrated maps' mean log-probability at the truth is at least theirs.
  {
    const auto raw = test::runCommand(tool("cvml-eval", "ours --split '" + runs.test_split.string() +
                                                            "' --temperature 1 --no-figures --workers 1 --threads 1 "
                                                            "-o raw"));
    INFO(raw.err);
    REQUIRE(raw.exit_code == 0);
    const auto rs = readCsv("raw/per_sample.csv");
    REQUIRE(rs.size() == ps.size());
    const auto pcol = static_cast<std::size_t>(std::find(ps[0].begin(), ps[0].end(), "ours_prob_gt") - ps[0].begin());
    double log_cal = 0, log_raw = 0;
    for (std::size_t i = 1; i < ps.size(); ++i) {
      CHECK(rs[i][col] == ps[i][col]);  // ours_error_m
      log_cal += std::log(std::stod(ps[i][pcol]));
      log_raw += std::log(std::stod(rs[i][pcol]));
    }
    CHECK(log_cal >= log_raw - 1e-4 * std::abs(log_raw));
    // The calibrated report's raw-map row is what the raw run reports.
    std::map<std::string, std::string> raw_metric;
    for (const auto& row : readCsv("raw/metrics.csv")) raw_metric[row[1] + "|" + row[2] + "|" + row[3]] = row[4];
    CHECK(std::stod(m("positives", "ours", "mean_prob_gt_raw")) ==
          Approx(std::stod(raw_metric.at("positives|ours|mean_prob_gt"))).epsilon(1e-5));
    CHECK(mdRow(md, "### Positives", "ours, raw maps (T = 1)")[2] == m("positives", "ours", "mean_prob_gt_raw"));
  }
  // The same weights given as a file: cvml-eval fits the temperature itself on the run's
  // validation split, and finds what cvml-train found there.
  {
    const auto file =
        test::runCommand(tool("cvml-eval", "ours --weights ours/best_weights.pt --split '" + runs.test_split.string() +
                                               "' --no-figures --workers 1 --threads 1 -o file"));
    INFO(file.err);
    REQUIRE(file.exit_code == 0);
    std::map<std::string, std::string> fm;
    for (const auto& row : readCsv("file/metrics.csv")) fm[row[1] + "|" + row[2] + "|" + row[3]] = row[4];
    CHECK(std::stod(fm.at("positives|ours|temperature")) ==
          Approx(std::stod(m("positives", "ours", "temperature"))).epsilon(1e-3));
    CHECK(readFile("file/report.md", "test").find("fitted by cvml-eval on the run's validation split") !=
          std::string::npos);
    CHECK(readFile("raw/report.md", "test").find("T = 1 (--temperature 1: the raw maps") != std::string::npos);
  }
  CHECK(seen["heatmap_"] == 3);  // best, median, worst
  // The heat-map figure's right half is coloured (the inferno palette under the patch), not grey.
  for (const auto& e : fs::directory_iterator("report/figures")) {
    if (!startsWith(e.path().filename().string(), "heatmap_")) continue;
    const cv::Mat img = cv::imread(e.path().string(), cv::IMREAD_COLOR);
    const cv::Mat right = img(cv::Rect(img.cols / 2 + 100, 100, 400, 400));
    std::vector<cv::Mat> ch;
    cv::split(right, ch);
    cv::Mat d;
    cv::absdiff(ch[2], ch[0], d);
    CHECK(cv::mean(d)[0] > 3);
  }
}

TEST_CASE("eval: output_subpixels = 2 reports positions in pixels and probabilities of half-pixel cells",
          "[eval][tool]") {
  const Runs runs("output_subpixels = 2\n");
  const std::string split = "'" + runs.test_split.string() + "'";
  const auto col = [](const std::vector<std::string>& header, const std::string& name) {
    const auto it = std::find(header.begin(), header.end(), name);
    REQUIRE(it != header.end());
    return static_cast<std::size_t>(it - header.begin());
  };
  const auto metrics = [](const fs::path& csv) {
    std::map<std::string, std::string> m;
    for (const auto& row : readCsv(csv)) m[row[1] + "|" + row[2] + "|" + row[3]] = row[4];
    return m;
  };
  // The trained run: its errors are cvml-train's own validation errors on this split (its
  // validation split too), both measured on the 256 x 256 map; the argmax lies on the half-pixel
  // lattice; CVR's prob@GT is its Gaussian's mass in the truth's half-pixel cell.
  {
    const auto r = test::runCommand(
        tool("cvml-eval", "ours --cvr cvr --split " + split + " --workers 1 --threads 1 --figure-cases 1 -o trained"));
    INFO(r.err);
    REQUIRE(r.exit_code == 0);
    auto m = metrics("trained/metrics.csv");
    CHECK(m.at("positives|uniform|prob_gt") == "1.52588e-05");  // 1 / 256^2
    const std::string md = readFile("trained/report.md", "test");
    CHECK(md.find("heat map: 256 x 256 cells of 1/2 px (model.output_subpixels = 2)") != std::string::npos);
    const auto ep = readCsv("ours/metrics_epochs.csv");
    const auto vm = col(ep[0], "val_mean_m");
    std::size_t best = 1;
    for (std::size_t i = 2; i < ep.size(); ++i)
      if (std::stod(ep[i][vm]) < std::stod(ep[best][vm])) best = i;
    CHECK(std::stod(m.at("positives|ours|mean_m")) == Approx(std::stod(ep[best][vm])).epsilon(1e-3));
    const auto cvr_ep = readCsv("cvr/metrics_epochs.csv");
    const auto cm = col(cvr_ep[0], "val_mean_m"), cs = col(cvr_ep[0], "cvr_sigma_px");
    std::size_t cbest = 1;
    for (std::size_t i = 2; i < cvr_ep.size(); ++i)
      if (std::stod(cvr_ep[i][cm]) < std::stod(cvr_ep[cbest][cm])) cbest = i;
    const double sigma = std::stod(cvr_ep[cbest][cs]);
    const auto ps = readCsv("trained/per_sample.csv");
    REQUIRE(ps.size() > 1);
    const std::size_t ox = col(ps[0], "ours_x"), tx = col(ps[0], "true_x"), cx = col(ps[0], "cvr_x"),
                      cp = col(ps[0], "cvr_prob_gt");
    double fine = 0, coarse = 0;
    for (std::size_t i = 1; i < ps.size(); ++i) {
      for (std::size_t a = 0; a < 2; ++a) {  // (j + 0.5) / 2: 4 x - 1 an even integer
        const double q = 4 * std::stod(ps[i][ox + a]) - 1;
        CHECK(q == Approx(std::round(q)).margin(1e-4));
        CHECK(std::fmod(std::round(q), 2.0) == 0);
      }
      const double x = std::stod(ps[i][cx]), y = std::stod(ps[i][cx + 1]);
      const double t = std::stod(ps[i][tx]), u = std::stod(ps[i][tx + 1]);
      const double p = gaussianCellProbability(2 * x, 2 * y, 2 * sigma, 2 * t, 2 * u, 256);
      CHECK(std::stod(ps[i][cp]) == Approx(p).epsilon(2e-3));
      fine += p;
      coarse += gaussianCellProbability(x, y, sigma, t, u, 128);
    }
    // A cell of a quarter of the area holds about a quarter of the Gaussian's mass.
    CHECK(fine / coarse == Approx(0.25).epsilon(0.1));
    // The heat-map figures render (the map drawn at its half-pixel spacing over the patch).
    int heatmaps = 0;
    for (const auto& e : fs::directory_iterator("trained/figures")) {
      if (!startsWith(e.path().filename().string(), "heatmap_")) continue;
      ++heatmaps;
      const cv::Mat img = cv::imread(e.path().string(), cv::IMREAD_COLOR);
      REQUIRE(!img.empty());
      CHECK(img.size() == cv::Size(1500, 640));
    }
    CHECK(heatmaps == 3);
  }
  // Known answers: the last conv's weights zero and its biases (0, 0, 5, 0), so every pixel's cell
  // (a, b) = (1, 0) -- its lower left quarter -- has logit 5 and the others 0. The argmax is the
  // first such cell in row-major order, (row 1, column 0), centre (0.25, 0.75) px; a truth in a
  // lower left quarter has probability e^5 / Z, any other 1 / Z, Z = 128^2 (e^5 + 3).
  {
    const TrainConfig c = TrainConfig::load("ours/config.toml", {});
    torch::manual_seed(0);
    CrossViewNet net(modelOptions(c));
    loadStateDict(*net, "ours/best_weights.pt");
    {
      torch::NoGradGuard ng;
      auto& last = net->stages.back().conv2;
      REQUIRE(last->bias.size(0) == 4);
      last->weight.zero_();
      last->bias.zero_();
      last->bias[2] = 5.0f;
    }
    saveStateDict(*net, "quarter.pt");
    const auto r = test::runCommand(tool("cvml-eval", "ours --weights quarter.pt --temperature 1 --split " + split +
                                                          " --no-figures --workers 1 --threads 1 -o quarter"));
    INFO(r.err);
    REQUIRE(r.exit_code == 0);
    const auto ps = readCsv("quarter/per_sample.csv");
    REQUIRE(ps.size() > 1);
    const std::size_t ox = col(ps[0], "ours_x"), tx = col(ps[0], "true_x"), mpp = col(ps[0], "mpp"),
                      err = col(ps[0], "ours_error_m"), prob = col(ps[0], "ours_prob_gt"),
                      peak = col(ps[0], "ours_peak");
    const double z = 128.0 * 128.0 * (std::exp(5.0) + 3);
    int in_quarter = 0;
    for (std::size_t i = 1; i < ps.size(); ++i) {
      CHECK(std::stod(ps[i][ox]) == Approx(0.25));
      CHECK(std::stod(ps[i][ox + 1]) == Approx(0.75));
      const double t = std::stod(ps[i][tx]), u = std::stod(ps[i][tx + 1]);
      CHECK(std::stod(ps[i][err]) == Approx(std::hypot(t - 0.25, u - 0.75) * std::stod(ps[i][mpp])).epsilon(1e-5));
      const bool quarter = static_cast<int>(std::floor(2 * u)) % 2 == 1 && static_cast<int>(std::floor(2 * t)) % 2 == 0;
      in_quarter += quarter;
      CHECK(std::stod(ps[i][prob]) == Approx((quarter ? std::exp(5.0) : 1.0) / z).epsilon(1e-5));
      CHECK(std::stod(ps[i][peak]) == Approx(std::exp(5.0) / z).epsilon(1e-5));
    }
    INFO(in_quarter << " of " << ps.size() - 1 << " truths in a lower left quarter");
    CHECK(in_quarter > 0);  // both branches of the probability checked
    CHECK(in_quarter < static_cast<int>(ps.size()) - 1);
  }
}

TEST_CASE("eval: bad input is one clear line and leaves no report", "[eval][tool]") {
  const Runs runs;
  const std::string split = "'" + runs.test_split.string() + "'";
  // A run folder that never finished an epoch: config.toml only.
  fs::create_directories("fresh");
  fs::copy_file("ours/config.toml", "fresh/config.toml");
  struct Case {
    std::string args, message;
  };
  const std::vector<Case> cases = {
      {"fresh --split " + split + " -o r1",
       "cvml-eval: eval: fresh: no best_weights.pt (the run has not finished an epoch"},
      {"nowhere --split " + split + " -o r2", "cvml-eval: eval: nowhere: no such run folder"},
      {"ours --split test1 -o r3", "cvml-eval: eval: test1: not a split of this run's dataset (vigor): "},
      {"ours --split " + split + " --cvr ours -o r4", "cvml-eval: eval: ours: --cvr needs a CVR run"},
      {"ours --split " + split + " --geotiff -o r5",
       "cvml-eval: eval: --geotiff needs samples cut from a georeferenced mosaic"},
      {"cvr --split " + split + " --temperature 2 -o r7", "cvml-eval: eval: --temperature scales heat maps"},
      {"ours --split " + split + " --temperature -1 -o r8", "cvml-eval: eval: --temperature must be within 0 .. 1000"},
      // A weights file has no recorded temperature: it is fitted on the run's validation split,
      // which here is damaged.
      {"noval --weights ours/best_weights.pt --split " + split + " -o r9",
       "cvml-eval: eval: " + fs::absolute("bad_val.txt").string() +
           ": the run's validation split, needed to fit its heat maps' temperature"},
  };
  fs::copy("ours", "noval");
  std::ofstream("bad_val.txt") << "not a VIGOR split line\n";
  {
    std::string cfg = readFile("noval/config.toml", "test");
    const auto at = cfg.find("\nval = ");
    REQUIRE(at != std::string::npos);
    cfg.replace(at, cfg.find('\n', at + 1) - at, "\nval = \"" + fs::absolute("bad_val.txt").string() + "\"");
    std::ofstream("noval/config.toml", std::ios::trunc) << cfg;
  }
  for (const auto& c : cases) {
    const auto r = test::runCommand(tool("cvml-eval", c.args));
    INFO(c.args);
    CHECK(r.exit_code == 1);
    CHECK_THAT(r.err, Catch::StartsWith(c.message));
    CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  }
  for (const char* d : {"r1", "r2", "r3", "r4", "r5", "r7", "r8", "r9"}) CHECK_FALSE(fs::exists(d));
  // An unreadable panorama, found in the middle of the evaluation: the error names it, and no
  // report (not even a partial one) is left.
  const auto lines = data::readVigorSplitFile(runs.test_split);
  const fs::path victim = fs::path("vigor/NewYork/panorama") / lines.at(3).panorama;
  const std::string bytes = readFile(victim, "test");
  std::ofstream(victim, std::ios::binary | std::ios::trunc)
      .write(bytes.data(), static_cast<std::streamsize>(bytes.size() / 3));
  const auto r = test::runCommand(tool("cvml-eval", "ours --split " + split + " --workers 1 -o r6"));
  CHECK(r.exit_code == 1);
  CHECK_THAT(r.err, Catch::Contains(victim.filename().string() + ": cannot decode"));
  CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  CHECK_FALSE(fs::exists("r6"));
  std::size_t hidden = 0;
  for (const auto& e : fs::directory_iterator(".")) hidden += startsWith(e.path().filename().string(), ".r6");
  CHECK(hidden == 0);
}

// A memory-bounds regression: cvml-eval kept each sample's name string, allocated in the loop between
// each batch's transient tensors, and glibc's heap grew ~110 KB per sample at this tiny
// configuration (~1 MB at the benchmark's: 12.5 GB for its 10000 test samples) for well under 1 KB
// of records. Peak RSS, the tool's own in one process (--workers 0), at 40 and at 1240 samples:
// the broken loop added ~140 MB between them; fixed, the two differ by the peak's noise (~10 MB).
TEST_CASE("eval: memory does not grow with the samples evaluated", "[eval][tool][limits]") {
  const Runs runs;
  {
    // 1248 lines: the test split 104 times over (a panorama may be listed again; each is evaluated).
    const std::string lines = readFile(runs.test_split, "test");
    std::ofstream f("repeated.txt");
    for (int i = 0; i < 104; ++i) f << lines;
  }
  const auto peak_mb = [&](int samples) {
    fs::remove("rss.txt");
    const std::string cmd = (test::toolsDir() / "cvml-test-peak-rss").string() + " rss.txt " +
                            tool("cvml-eval",
                                 "ours --split repeated.txt --no-figures --workers 0 --threads 1 "
                                 "--overwrite -o mem --max-samples " +
                                     std::to_string(samples));
    const auto r = test::runCommand(cmd);
    INFO(r.err);
    REQUIRE(r.exit_code == 0);
    REQUIRE(readCsv("mem/per_sample.csv").size() == static_cast<std::size_t>(samples) + 1);
    return std::stod(readFile("rss.txt", "test")) / 1024.0;
  };
  const double few = peak_mb(40), many = peak_mb(1240);
  INFO("peak RSS " << few << " MB at 40 samples, " << many << " MB at 1240");
  CHECK(many - few < 40.0);
}

TEST_CASE("eval: a RobotCar run over several traversals, with heat maps as GeoTIFFs on the patches' georeference",
          "[eval][tool]") {
  // k = model.output_subpixels: the GeoTIFF then has k L x k L cells, each 1 / k of a patch pixel.
  const int k = GENERATE(1, 2);
  INFO("output_subpixels " << k);
  const int side = 128 * k;
  const fs::path s = test::synthSmall();
  fs::remove_all("rc");
  fs::remove_all("rcr");
  std::ofstream("rc.toml")
      << "[data]\ndataset = \"robotcar\"\nroot = \"" << (s / "robotcar").string() << "\"\n"
      << "train = \"training\"\nval = \"validation\"\nmap = \"" << (s / "world/satellite.tif").string()
      << "\"\nground_width = 96\nground_height = 64\nworkers = 1\n"
      << "[model]\nsatellite_size = 128\ncells = 4\nwidth = 0.0625\ndecoder_floor = 8\noutput_subpixels = " << k
      << "\n[train]\nepochs = 1\nsteps_per_epoch = 4\nval_batches = 1\nbatch_size = 4\nlr = 1e-4\nthreads = 1\n";
  REQUIRE(test::runCommand(tool("cvml-train", "--config rc.toml -o rc")).exit_code == 0);
  const auto r = test::runCommand(tool("cvml-eval",
                                       "rc --split test1 --split test2 --max-samples 12 --geotiff "
                                       "--orientation --workers 1 --threads 1 -o rcr"));
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  const std::string md = readFile("rcr/report.md", "test");
  // Per-traversal tables and their mean +- std (the paper's Table 2 layout).
  CHECK_THAT(md,
             Catch::Contains("## test1") && Catch::Contains("## test2") && Catch::Contains("## Across the 2 splits"));
  std::map<std::string, double> v;
  for (const auto& row : readCsv("rcr/metrics.csv"))
    if (row.size() == 5 && row[1] == "positives") v[row[0] + "|" + row[2] + "|" + row[3]] = std::atof(row[4].c_str());
  CHECK(v.at("splits|ours|median_m_mean") ==
        Approx((v.at("test1|ours|median_m") + v.at("test2|ours|median_m")) / 2).epsilon(1e-5));
  CHECK(v.at("splits|ours|median_m_std") ==
        Approx(std::fabs(v.at("test1|ours|median_m") - v.at("test2|ours|median_m")) / 2).epsilon(1e-4));
  // The GeoTIFFs: the true camera pixel of each case, through the file's geotransform, is the
  // pose's UTM position projected into the mosaic's CRS (PROJ, independently of the sampler).
  std::map<std::string, data::Pose> poses;
  for (const char* split : {"test1", "test2"})
    for (const auto& p : data::readRobotCarSplitPoses(s / "robotcar", split)) poses[p.ground] = p;
  std::map<std::string, std::pair<double, double>> truth;  // name -> true pixel (first case of that name)
  for (const auto& row : readCsv("rcr/per_sample.csv"))
    if (row.size() > 4 && row[0] != "split")
      truth.emplace(row[0] + "|" + row[2], std::make_pair(std::stod(row[3]), std::stod(row[4])));
  int checked = 0;
  GDALAllRegister();
  for (const auto& e : fs::directory_iterator("rcr/geotiff")) {
    GDALDataset* ds = static_cast<GDALDataset*>(GDALOpen(e.path().c_str(), GA_ReadOnly));
    REQUIRE(ds);
    CHECK(ds->GetRasterXSize() == side);
    CHECK(ds->GetRasterYSize() == side);
    CHECK(ds->GetRasterBand(1)->GetRasterDataType() == GDT_Float32);
    std::vector<float> p(static_cast<std::size_t>(side * side));
    REQUIRE(ds->GetRasterBand(1)->RasterIO(GF_Read, 0, 0, side, side, p.data(), side, side, GDT_Float32, 0, 0) ==
            CE_None);
    double sum = 0;
    for (float x : p) sum += x;
    CHECK(sum == Approx(1.0).epsilon(1e-4));
    double gt[6];
    REQUIRE(ds->GetGeoTransform(gt) == CE_None);
    const geo::Crs crs = geo::Crs::fromWkt(ds->GetProjectionRef());
    GDALClose(ds);
    // Which case is this? The report lists it; match on the split in its name and try the cases.
    const std::string split = e.path().filename().string().find("test1") != std::string::npos ? "test1" : "test2";
    const geo::CrsTransform utm_to_map(geo::Crs::fromEpsg(32630), crs);
    bool matched = false;
    for (const auto& [key, px] : truth) {
      if (key.rfind(split + "|", 0) != 0) continue;
      const data::Pose& pose = poses.at(key.substr(split.size() + 1));
      const geo::Vec2 w = utm_to_map.apply({pose.x, pose.y});
      // The true pixel in the heat map's cells (k per pixel), through the file's geotransform.
      const double cx = k * px.first, cy = k * px.second;
      const double wx = gt[0] + gt[1] * cx + gt[2] * cy, wy = gt[3] + gt[4] * cx + gt[5] * cy;
      if (std::hypot(wx - w.x, wy - w.y) < 0.05) matched = true;  // 5 cm (0.5 px at the mosaic's 0.09 m)
    }
    CHECK(matched);
    ++checked;
  }
  CHECK(checked == 6);  // best, median, worst of 2 splits
}
