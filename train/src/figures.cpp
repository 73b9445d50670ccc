#include "figures.hpp"

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/train/eval_stats.hpp"

namespace fs = std::filesystem;

namespace cvml::train::figures {

namespace {

const char* kColours[] = {"#d62728", "#1f77b4", "#7f7f7f", "#2ca02c", "#9467bd", "#ff7f0e"};

// A gnuplot single-quoted string: a quote is written twice.
std::string q(const std::string& s) {
  std::string out = "'";
  for (char ch : s) out += ch == '\'' ? std::string("''") : std::string(1, ch);
  return out + "'";
}

// A title or legend entry: gnuplot's enhanced text mode would read _ ^ { } @ & ~ as markup.
std::string t(const std::string& s) {
  std::string out;
  for (char ch : s) {
    if (std::string("_^{}@&~").find(ch) != std::string::npos) out += '\\';
    out += ch;
  }
  return q(out);
}

std::string header(const fs::path& png, int w, int h) {
  return "set terminal pngcairo size " + std::to_string(w) + "," + std::to_string(h) +
         " enhanced font 'DejaVu Sans,11'\nset output " + q(png.filename().string()) +
         "\nset grid lc rgb '#dddddd'\nset key top right\n";
}

fs::path srcDir(const fs::path& png) {
  const fs::path d = png.parent_path() / "src";
  fs::create_directories(d);
  return d;
}

void writeText(const fs::path& p, const std::string& s) {
  std::ofstream f(p);
  f << s;
  if (!f) throw Error("eval", p.string() + ": cannot write");
}

// Writes the script next to its data and runs it from the figure folder (outputs are relative).
void draw(const fs::path& png, const std::string& script) {
  const fs::path gp = srcDir(png) / (png.stem().string() + ".gp");
  writeText(gp, "# run from the figure folder: cd .. && gnuplot src/" + gp.filename().string() + "\n" + script);
  runGnuplot(gp, png.parent_path());
  if (!fs::is_regular_file(png) || fs::file_size(png) == 0)
    throw Error("eval", gp.string() + ": gnuplot wrote no " + png.filename().string());
}

std::string dataPath(const fs::path& png, const std::string& suffix) {
  return "src/" + png.stem().string() + suffix;
}

}  // namespace

bool gnuplotAvailable() {
  const char* path = std::getenv("PATH");
  for (const auto& dir : split(path ? path : "/usr/bin", ':'))
    if (!dir.empty() && ::access((std::string(dir) + "/gnuplot").c_str(), X_OK) == 0) return true;
  return false;
}

void runGnuplot(const fs::path& script_path, const fs::path& cwd) {
  const fs::path script = fs::absolute(script_path);
  if (!gnuplotAvailable())
    throw Error("eval", "gnuplot is not installed (apt-get install gnuplot-nox), or use --no-figures");
  const fs::path err = script.string() + ".stderr";
  const pid_t pid = ::fork();
  if (pid < 0) throw Error("eval", "cannot start gnuplot");
  if (pid == 0) {
    const int fd = ::open(err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd >= 0) {
      ::dup2(fd, 2);
      ::dup2(fd, 1);
    }
    if (!cwd.empty() && ::chdir(cwd.c_str()) != 0) ::_exit(126);
    ::execlp("gnuplot", "gnuplot", script.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  std::string first;
  if (fs::is_regular_file(err)) {
    for (const auto& l : readLines(err, "eval"))
      if (!trim(l).empty()) {
        first = std::string(trim(l));
        break;
      }
    if (WIFEXITED(status) && WEXITSTATUS(status) == 0) fs::remove(err);
  }
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)
    throw Error("eval", script.string() + ": gnuplot failed" + (first.empty() ? std::string() : ": " + first));
}

void errorFigure(const fs::path& png, const std::string& title, const std::vector<Series>& errors) {
  double hi = 0;
  for (const auto& s : errors)
    for (double v : s.values)
      if (std::isfinite(v)) hi = std::max(hi, v);
  hi = hi > 0 ? hi * 1.02 : 1;
  const int bins = 30;
  std::string hist = "# bin_centre_m";
  for (const auto& s : errors) hist += " " + csvField(s.name);
  hist += "\n";
  std::vector<std::vector<std::size_t>> h;
  for (const auto& s : errors) h.push_back(histogram(s.values, 0, hi, bins));
  for (int b = 0; b < bins; ++b) {
    hist += formatDouble((b + 0.5) * hi / bins);
    for (const auto& c : h) hist += " " + std::to_string(c[static_cast<std::size_t>(b)]);
    hist += "\n";
  }
  writeText(srcDir(png) / (png.stem().string() + "_hist.dat"), hist);
  std::string script = header(png, 1200, 480) + "set multiplot layout 1,2 title " + t(title) + "\n";
  script += "set xlabel 'localization error (m)'\nset ylabel 'samples'\nset title 'histogram'\nset xrange [0:" +
            formatDouble(hi) + "]\nset yrange [0:*]\nplot ";
  for (std::size_t i = 0; i < errors.size(); ++i)
    script += std::string(i ? ", " : "") + q(dataPath(png, "_hist.dat")) + " using 1:" + std::to_string(i + 2) +
              " with histeps lw 2 lc rgb '" + kColours[i % 6] + "' title " + q(errors[i].name);
  script +=
      "\nset ylabel 'fraction of samples'\nset title 'cumulative distribution'\nset yrange [0:1]\nset key bottom "
      "right\nplot ";
  for (std::size_t i = 0; i < errors.size(); ++i) {
    std::vector<double> v;
    for (double x : errors[i].values)
      if (std::isfinite(x)) v.push_back(x);
    std::sort(v.begin(), v.end());
    std::string cdf = "# error_m fraction\n0 0\n";
    for (std::size_t k = 0; k < v.size(); ++k)
      cdf += formatDouble(v[k]) + " " + formatDouble(static_cast<double>(k + 1) / v.size()) + "\n";
    const std::string name = "_cdf" + std::to_string(i) + ".dat";
    writeText(srcDir(png) / (png.stem().string() + name), cdf);
    script += std::string(i ? ", " : "") + q(dataPath(png, name)) + " using 1:2 with steps lw 2 lc rgb '" +
              kColours[i % 6] + "' title " + q(errors[i].name);
  }
  script += "\nunset multiplot\n";
  draw(png, script);
}

void rankingFigure(const fs::path& png, const std::string& title, const std::vector<double>& percents,
                   const std::vector<double>& mean_m, const std::vector<double>& median_m, double overall_median_m) {
  std::string d = "# top_percent mean_m median_m\n";
  for (std::size_t i = 0; i < percents.size(); ++i)
    d += formatDouble(percents[i]) + " " + formatDouble(mean_m[i]) + " " + formatDouble(median_m[i]) + "\n";
  writeText(srcDir(png) / (png.stem().string() + ".dat"), d);
  std::string script = header(png, 720, 480) + "set title " + t(title) +
                       "\nset xlabel 'most confident samples kept (%)'\nset ylabel 'localization error (m)'\n"
                       "set xrange [100:0]\nset yrange [0:*]\n";
  script += "plot " + q(dataPath(png, ".dat")) + " using 1:2 with linespoints lw 2 pt 7 lc rgb '" + kColours[0] +
            "' title 'mean', " + q(dataPath(png, ".dat")) + " using 1:3 with linespoints lw 2 pt 5 lc rgb '" +
            kColours[1] + "' title 'median', " + formatDouble(overall_median_m) +
            " with lines dt 2 lc rgb '#555555' title 'median of all'\n";
  draw(png, script);
}

void orientationFigure(const fs::path& png, const std::string& title, const std::vector<std::size_t>& counts) {
  std::string d = "# error_deg samples\n";
  for (std::size_t i = 0; i < counts.size(); ++i) d += formatDouble(i * 22.5) + " " + std::to_string(counts[i]) + "\n";
  writeText(srcDir(png) / (png.stem().string() + ".dat"), d);
  std::string script = header(png, 720, 480) + "set title " + t(title) +
                       "\nset xlabel 'orientation error (deg)'\nset ylabel 'samples'\nset xrange [-11.25:191.25]\n"
                       "set xtics 0,22.5,180\nset yrange [0:*]\nset boxwidth 18\nset style fill solid 0.7\n";
  script += "plot " + q(dataPath(png, ".dat")) + " using 1:2 with boxes lc rgb '" + kColours[0] + "' title 'ours'\n";
  draw(png, script);
}

void noiseFigure(const fs::path& png, const std::string& title, const std::vector<double>& noise_deg,
                 const std::vector<Series>& median_m) {
  std::string d = "# noise_deg";
  for (const auto& s : median_m) d += " " + csvField(s.name);
  d += "\n";
  for (std::size_t i = 0; i < noise_deg.size(); ++i) {
    d += formatDouble(noise_deg[i]);
    for (const auto& s : median_m) d += " " + formatDouble(s.values.at(i));
    d += "\n";
  }
  writeText(srcDir(png) / (png.stem().string() + ".dat"), d);
  std::string script = header(png, 720, 480) + "set title " + t(title) +
                       "\nset xlabel 'heading noise, uniform in ±x (deg)'\nset ylabel 'median error (m)'\n"
                       "set yrange [0:*]\nset key top left\nplot ";
  for (std::size_t i = 0; i < median_m.size(); ++i)
    script += std::string(i ? ", " : "") + q(dataPath(png, ".dat")) + " using 1:" + std::to_string(i + 2) +
              " with linespoints lw 2 pt 7 lc rgb '" + kColours[i % 6] + "' title " + q(median_m[i].name);
  draw(png, script + "\n");
}

void heatmapFigure(const fs::path& png, const HeatmapCase& c) {
  const fs::path src = srcDir(png);
  const std::string stem = png.stem().string();
  const auto writeBin = [&](const std::string& name, const void* data, std::size_t bytes) {
    std::ofstream f(src / (stem + name), std::ios::binary);
    f.write(static_cast<const char*>(data), static_cast<std::streamsize>(bytes));
    if (!f) throw Error("eval", (src / (stem + name)).string() + ": cannot write");
  };
  writeBin("_ground.rgb", c.ground_rgb.data(), c.ground_rgb.size());
  writeBin("_satellite.rgb", c.satellite_rgb.data(), c.satellite_rgb.size());
  const std::string L = std::to_string(c.size);
  const double aspect = static_cast<double>(c.ground_height) / c.ground_width;
  std::string script = header(png, 1500, 640) + "set multiplot title " + t(c.title) + "\nunset grid\n";
  // Ground image, left, at its own aspect ratio.
  script += "set origin 0,0.05\nset size 0.5,0.85\nset size ratio " + formatDouble(aspect) +
            "\nset title 'ground image'\nunset key\nset xrange [0:" + std::to_string(c.ground_width) +
            "]\nset yrange [" + std::to_string(c.ground_height) + ":0]\nset xlabel 'x (px)'\nset ylabel 'y (px)'\n";
  script += "plot " + q("src/" + stem + "_ground.rgb") + " binary array=(" + std::to_string(c.ground_width) + "," +
            std::to_string(c.ground_height) + ") format='%uchar' origin=(0.5,0.5) with rgbimage\n";
  // Satellite patch over the log-probability map, right.
  script += "set origin 0.5,0.0\nset size 0.5,0.95\nset size ratio 1\nset xrange [0:" + L + "]\nset yrange [" + L +
            ":0]\nset title 'satellite patch, log_{10} p of our heat map'\nset key outside bottom horizontal\n";
  std::string plots;
  if (!c.log10_prob.empty()) {
    writeBin("_log10p.f32", c.log10_prob.data(), c.log10_prob.size() * sizeof(float));
    const float top = *std::max_element(c.log10_prob.begin(), c.log10_prob.end());
    script += "set palette defined (0 '#000004', 1 '#51127c', 2 '#b73779', 3 '#fc8961', 4 '#fcfdbf')\nset cbrange [" +
              formatDouble(std::floor(top) - 4) + ":" + formatDouble(std::ceil(top)) + "]\nset cblabel 'log_{10} p'\n";
    // k L x k L cells of 1 / k px, drawn in satellite pixels: spacing 1 / k, the first centre at 0.5 / k.
    const std::string side = std::to_string(c.size * c.map_subpixels), cell = formatDouble(1.0 / c.map_subpixels),
                      first = formatDouble(0.5 / c.map_subpixels);
    plots += q("src/" + stem + "_log10p.f32") + " binary array=(" + side + "," + side + ") dx=" + cell + " dy=" + cell +
             " format='%float' origin=(" + first + "," + first + ") with image notitle, ";
  }
  plots += q("src/" + stem + "_satellite.rgb") + " binary array=(" + L + "," + L +
           ") format='%uchar%uchar%uchar' origin=(0.5,0.5) using 1:2:3:(" + (c.log10_prob.empty() ? "255" : "110") +
           ") with rgbalpha notitle";
  std::string points = "$points << EOD\n" + formatDouble(c.true_x) + " " + formatDouble(c.true_y) + " 0\n";
  if (c.ours_x >= 0) points += formatDouble(c.ours_x) + " " + formatDouble(c.ours_y) + " 1\n";
  if (c.cvr_x >= 0) points += formatDouble(c.cvr_x) + " " + formatDouble(c.cvr_y) + " 2\n";
  points += "EOD\n";
  plots += ", $points using 1:($3==0?$2:NaN) with points pt 6 ps 3 lw 3 lc rgb '#00ff00' title 'true position'";
  if (c.ours_x >= 0)
    plots += ", $points using 1:($3==1?$2:NaN) with points pt 2 ps 3 lw 3 lc rgb '#00ffff' title 'ours (argmax)'";
  if (c.cvr_x >= 0) plots += ", $points using 1:($3==2?$2:NaN) with points pt 8 ps 3 lw 3 lc rgb '#ff8c00' title 'CVR'";
  script = points + script + "plot " + plots + "\nunset multiplot\n";
  draw(png, script);
}

}  // namespace cvml::train::figures
