#include "cvml/data/sample_job.hpp"

#include <cmath>
#include <cstdio>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/hash.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/report.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/robotcar.hpp"
#include "cvml/data/vigor.hpp"

namespace fs = std::filesystem;

namespace cvml::data {

SampleReport runSampleJob(const SampleJob& job) {
  job.sampler.check();
  RunReport rep("cvml-sample");  // starts the clock of its timings
  // cvml parallelises over patches itself; OpenCV's own pool would oversubscribe the cores.
  cv::setNumThreads(1);
  AtomicDirectory out_dir(job.output_dir, job.overwrite, "sample");
  const geo::RasterReader map(job.map, "sample");
  const PatchSampler sampler(map, job.pose_crs, job.sampler);
  struct Task {
    std::size_t pose;
    PatchGeometry g;
    std::string name;
    std::uint64_t checksum = 0;
    std::size_t invalid = 0;
    bool skip = false;
  };
  std::vector<Task> tasks;
  SampleReport report;
  report.poses = job.poses.size();
  for (std::size_t i = 0; i < job.poses.size(); ++i) {
    const Pose& p = job.poses[i];
    PatchSampler::MapPose mp;
    try {
      mp = sampler.toMap(p);
    } catch (const Error& e) {
      throw Error("sample", where(p.source, p.line) + ": pose (" + formatDouble(p.x) + ", " + formatDouble(p.y) +
                                "): " + e.message());
    }
    const bool inside = mp.px.x >= 0 && mp.px.y >= 0 && mp.px.x < map.width() && mp.px.y < map.height();
    if (!inside) {
      if (job.sampler.edge != EdgePolicy::kSkip)
        throw Error("sample", where(p.source, p.line) + ": pose (" + formatDouble(p.x) + ", " + formatDouble(p.y) +
                                  ") is outside the map " + job.map.string() + " (map pixel " +
                                  formatDouble(std::round(mp.px.x)) + ", " + formatDouble(std::round(mp.px.y)) + ")");
      ++report.skipped;
      continue;
    }
    for (const PatchGeometry& g : sampler.geometries(mp, i)) {
      Task t;
      t.pose = i;
      t.g = g;
      t.name = g.orientation >= 0
                   ? std::to_string(i) + "_" + (g.orientation < 10 ? "0" : "") + std::to_string(g.orientation) + ".png"
                   : std::to_string(i) + ".png";
      tasks.push_back(std::move(t));
    }
  }
  rep.phase("poses_placed");
  const int S = job.sampler.patch_size;
  const fs::path tmp = out_dir.tempPath();
  Progress progress(job.label, tasks.size());
  // One patch buffer per worker (scratch: every patch is checksummed and written before the next).
  std::vector<std::vector<std::uint8_t>> buffers(static_cast<std::size_t>(parallelWorkers(tasks.size(), job.threads)),
                                                 std::vector<std::uint8_t>(static_cast<std::size_t>(S) * S * 3));
  sampler.prepare(job.threads);
  parallelFor(
      tasks.size(), job.threads,
      [&](std::size_t i, int worker) {
        Task& t = tasks[i];
        std::vector<std::uint8_t>& rgb = buffers[static_cast<std::size_t>(worker)];
        t.invalid = sampler.warp(t.g, rgb.data());
        if (t.invalid) {
          const Pose& p = job.poses[t.pose];
          if (job.sampler.edge == EdgePolicy::kError)
            throw Error("sample", where(p.source, p.line) + ": the patch of pose (" + formatDouble(p.x) + ", " +
                                      formatDouble(p.y) + ") leaves the map or meets nodata (" +
                                      std::to_string(t.invalid) + " px; use --edge skip or pad)");
          if (job.sampler.edge == EdgePolicy::kSkip) {
            t.skip = true;
            return;
          }
        }
        t.checksum = patchChecksum(rgb.data(), rgb.size());
        if (job.write_images) {
          cv::Mat img(S, S, CV_8UC3, rgb.data()), bgr;
          cv::cvtColor(img, bgr, cv::COLOR_RGB2BGR);
          if (!cv::imwrite((tmp / t.name).string(), bgr, {cv::IMWRITE_PNG_COMPRESSION, 1}))
            throw Error("sample", (job.output_dir / t.name).string() + ": cannot write");
        }
      },
      &progress);
  progress.finish();

  std::string csv = std::string(kManifestHeader) + "\n";
  for (const Task& t : tasks) {
    if (t.skip) {
      ++report.skipped;
      continue;
    }
    if (t.invalid) ++report.padded;
    ++report.patches;
    const Pose& p = job.poses[t.pose];
    const auto& m = t.g.patch_from_map;
    char sum[24];
    std::snprintf(sum, sizeof sum, "%016llx", static_cast<unsigned long long>(t.checksum));
    csv += csvField(p.ground) + "," + t.name + "," + formatDouble(t.g.cam_patch.x) + "," +
           formatDouble(t.g.cam_patch.y) + "," + formatDouble(t.g.heading_deg) + "," + formatDouble(t.g.mpp) + "," +
           formatDouble(p.x) + "," + formatDouble(p.y) + "," + formatDouble(t.g.cam_map.x) + "," +
           formatDouble(t.g.cam_map.y) + "," + formatDouble(m.a()) + "," + formatDouble(m.b()) + "," +
           formatDouble(m.c()) + "," + formatDouble(m.d()) + "," + formatDouble(m.e()) + "," + formatDouble(m.f()) +
           "," + std::to_string(job.sampler.seed) + "," + sum + "\n";
  }
  writeFileAtomic(tmp / "manifest.csv", csv, false, "sample");
  const std::string map_name = fs::absolute(job.map).lexically_normal().string();
  std::error_code ec;
  const auto map_bytes = fs::file_size(job.map, ec);
  if (ec) throw Error("sample", job.map.string() + ": " + ec.message());
  if (job.map_sha256.empty())
    rep.addInput(map_name, job.map, {{"role", "map"}});
  else
    rep.addInputHashed(map_name, job.map_sha256, map_bytes, {{"role", "map"}});
  for (const fs::path& f : job.pose_files) rep.addInput(f.string(), f, {{"role", "poses"}});
  rep.addOutputBytes("manifest.csv", csv, {{"rows", report.patches}});
  rep.options() = {{"mode", enumName(kSampleModeNames, job.sampler.mode)},
                   {"edge", enumName(kEdgePolicyNames, job.sampler.edge)},
                   {"offset_distribution", enumName(kOffsetDistributionNames, job.sampler.offset_distribution)},
                   {"max_offset_px", job.sampler.max_offset_px},
                   {"source_size_px", job.sampler.source_size},
                   {"patch_size_px", job.sampler.patch_size},
                   {"seed", job.sampler.seed},
                   {"images", job.write_images}};
  rep["poses"] = report.poses;
  rep["patches"] = report.patches;
  rep["skipped"] = report.skipped;
  rep["padded"] = report.padded;
  rep.phase("patches_written");
  // Names from the user's files need not be UTF-8: invalid bytes become U+FFFD in this report.
  rep.write(tmp / "report.json", false, "sample", ReportUtf8::kReplace);
  out_dir.commit();
  return report;
}

std::size_t runVigorSampleJob(const VigorSampleJob& job) {
  std::vector<std::string> cities = job.cities;
  if (cities.empty())
    for (const auto& c : vigorCities()) cities.push_back(c.name);
  if (job.resize < 0 || job.resize > 4096) throw Error("sample", "--resize must be in [0, 4096]");
  const fs::path splits = fs::is_directory(job.root / "splits") ? job.root / "splits" : job.root;
  AtomicDirectory out(job.output_dir, job.overwrite, "sample");
  cv::setNumThreads(1);
  RunReport rep("cvml-sample");  // OUT/report.json
  const auto relToRoot = [&](const fs::path& p) { return fs::relative(p, job.root).generic_string(); };
  const std::string suffix = job.labels == VigorLabels::kCorrected ? "__corrected" : "";
  std::size_t rows = 0;
  for (const std::string& city : cities) {
    const VigorCity* info = findVigorCity(city);
    if (!info) throw Error("sample", "unknown VIGOR city '" + city + "'");
    const double mpp = job.labels == VigorLabels::kCorrected ? info->metres_per_pixel : kVigorOriginalMetresPerPixel;
    std::vector<VigorLine> lines;
    const fs::path all = splits / city / ("pano_label_balanced" + suffix + ".txt");
    if (fs::is_regular_file(all)) {
      lines = readVigorSplitFile(all);
      rep.addInput(relToRoot(all), all, {{"lines", lines.size()}});
    } else {
      for (const char* part : {"same_area_balanced_train", "same_area_balanced_test"}) {
        const fs::path p = splits / city / (std::string(part) + suffix + ".txt");
        if (!fs::is_regular_file(p)) throw Error("sample", "city " + city + ": " + p.string() + " not found");
        const auto l = readVigorSplitFile(p);
        rep.addInput(relToRoot(p), p, {{"lines", l.size()}});
        lines.insert(lines.end(), l.begin(), l.end());
      }
    }
    const double s = job.resize > 0 ? job.resize / static_cast<double>(kVigorSatelliteSizePx) : 1.0;
    std::string csv = "panorama,satellite,kind,cam_x,cam_y,mpp\n";
    std::vector<std::string> sats;
    for (const VigorLine& l : lines)
      for (int k = 0; k < 4; ++k) {
        const auto& p = l.pairs[k];
        const geo::Vec2 cam = panoPixelInSatellite(p);
        csv += csvField(l.panorama) + "," + csvField(p.satellite) + "," + (k == 0 ? "positive" : "semi_positive") +
               "," + formatDouble(cam.x * s) + "," + formatDouble(cam.y * s) + "," + formatDouble(mpp / s) + "\n";
        sats.push_back(p.satellite);
        ++rows;
      }
    fs::create_directories(out.tempPath() / city);
    writeFileAtomic(out.tempPath() / city / "manifest.csv", csv, false, "sample");
    rep.addOutputBytes(city + "/manifest.csv", csv, {{"rows", 4 * lines.size()}});
    if (job.write_images && job.resize > 0) {
      std::sort(sats.begin(), sats.end());
      sats.erase(std::unique(sats.begin(), sats.end()), sats.end());
      fs::create_directories(out.tempPath() / city / "satellite");
      Progress progress("sample vigor " + city, sats.size());
      parallelFor(
          sats.size(), job.threads,
          [&](std::size_t i) {
            const fs::path src = job.root / city / "satellite" / sats[i];
            const cv::Mat img = cv::imread(src.string(), cv::IMREAD_COLOR);
            if (img.empty()) throw Error("sample", src.string() + ": cannot read the satellite image");
            cv::Mat small;
            cv::resize(img, small, cv::Size(job.resize, job.resize), 0, 0, cv::INTER_AREA);
            if (!cv::imwrite((out.tempPath() / city / "satellite" / sats[i]).string(), small))
              throw Error("sample", (job.output_dir / city / "satellite" / sats[i]).string() + ": cannot write");
          },
          &progress);
      rep["resized_satellite_images"][city] = sats.size();
    }
  }
  rep.phase("written");
  rep.options() = {{"cities", cities},
                   {"labels", enumName(kVigorLabelsNames, job.labels)},
                   {"resize", job.resize},
                   {"images", job.write_images}};
  rep["kind"] = "vigor";
  rep["root"] = fs::absolute(job.root).lexically_normal().string();  // inputs' paths are relative to it
  rep["pairs"] = rows;
  rep.write(out.tempPath() / "report.json", false, "sample", ReportUtf8::kReplace);
  out.commit();
  return rows;
}

void runSample(const SampleRequest& r) {
  SamplerOptions so = r.sampler;
  so.patch_size = r.resize > 0 ? r.resize : so.source_size;
  so.check();
  if (r.source == PoseSource::kVigorSplit) {
    if (r.root.empty()) throw Error("sample", "--split vigor needs --root");
    VigorSampleJob vj;
    vj.root = r.root;
    vj.output_dir = r.output;
    vj.cities = r.cities;
    vj.labels = r.labels;
    vj.resize = r.resize;
    vj.write_images = r.write_images;
    vj.overwrite = r.overwrite;
    vj.threads = r.threads;
    const std::size_t n = runVigorSampleJob(vj);
    log::info("sample: vigor: {} panorama-satellite pairs", n);
    return;
  }
  if (r.map.empty()) throw Error("sample", "--map is required");
  if (r.source == PoseSource::kRobotCarSplit && r.root.empty()) throw Error("sample", "--split robotcar needs --root");
  AtomicDirectory out(r.output, r.overwrite, "sample");
  std::string map_sha256;  // hashed once for the reports of all splits
  const auto run = [&](std::vector<Pose> poses, std::vector<fs::path> files, const geo::Crs& crs,
                       const std::string& name) {
    if (map_sha256.empty()) map_sha256 = sha256HexOfFile(r.map, "sample");
    SampleJob job;
    job.poses = std::move(poses);
    job.pose_files = std::move(files);
    job.map_sha256 = map_sha256;
    job.pose_crs = crs;
    job.map = r.map;
    job.output_dir = out.tempPath() / name;
    job.sampler = so;
    job.sampler.mode = r.mode.value_or(name == "training" ? SampleMode::kTrain : SampleMode::kTest);
    job.write_images = r.write_images;
    job.threads = r.threads;
    job.label = "sample " + name;
    const SampleReport rep = runSampleJob(job);
    log::info("sample: {}: {} patches from {} poses ({} skipped, {} padded)", name, rep.patches, rep.poses, rep.skipped,
              rep.padded);
  };
  if (r.source == PoseSource::kRobotCarSplit) {
    for (const std::string& s : r.splits)
      run(readRobotCarSplitPoses(r.root, s), robotCarSplitFiles(r.root, s), geo::Crs::fromEpsg(kRobotCarEpsg), s);
  } else {
    PoseFile file = readPoseFile(r.poses, r.pose_crs, r.yaw_convention, r.heading_radians);
    run(std::move(file.poses), {r.poses}, geo::Crs::fromUserInput(file.crs), r.poses.stem().string());
  }
  out.commit();
}

}  // namespace cvml::data
