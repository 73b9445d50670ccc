// The shared-memory loader: determinism across worker counts, zero copy, resume, failures
// (killed workers, a killed parent, corrupt images), and agreement with cvml-sample.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>
#include <thread>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/image_io.hpp"
#include "cvml/loader/datasets.hpp"
#include "cvml/loader/loader.hpp"
#include "test_support.hpp"

namespace fs = std::filesystem;
using namespace cvml;
using namespace cvml::loader;
using cvml::geo::Vec2;

namespace {

// A plain dataset with known content: x = 4 draws of the sample's own stream, idx = the index.
class CountingDataset : public Dataset {
 public:
  explicit CountingDataset(std::size_t n, int delay_ms = 0, std::set<std::size_t> bad = {})
      : n_(n), delay_ms_(delay_ms), bad_(std::move(bad)) {}
  std::size_t size() const override { return n_; }
  std::vector<FieldSpec> fields() const override {
    return {{"x", DType::kFloat32, {4}}, {"idx", DType::kInt64, {1}}, {"epoch", DType::kInt64, {1}}};
  }
  void sample(const SampleContext& ctx, const SampleOut& out) override {
    if (delay_ms_) std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms_));
    if (bad_.count(ctx.index)) throw Error("test", "images/" + std::to_string(ctx.index) + ".jpg: cannot decode");
    Pcg32 rng = ctx.rng();
    for (int i = 0; i < 4; ++i) out.as<float>(0)[i] = static_cast<float>(rng.uniform01());
    out.as<std::int64_t>(1)[0] = static_cast<std::int64_t>(ctx.index);
    out.as<std::int64_t>(2)[0] = static_cast<std::int64_t>(ctx.epoch);
  }

 private:
  std::size_t n_;
  int delay_ms_;
  std::set<std::size_t> bad_;
};

// Every byte of every field of a batch.
std::vector<std::uint8_t> bytesOf(const Batch& b) {
  std::vector<std::uint8_t> out;
  for (std::size_t f = 0; f < b.fields->size(); ++f) {
    const auto* p = static_cast<const std::uint8_t*>(b.data[f]);
    out.insert(out.end(), p, p + (*b.fields)[f].bytes() * static_cast<std::size_t>(b.size));
  }
  return out;
}

std::vector<std::vector<std::uint8_t>> epochBytes(Loader& l, std::uint64_t epoch) {
  l.start({epoch, 0});
  std::vector<std::vector<std::uint8_t>> out;
  while (auto b = l.next()) out.push_back(bytesOf(*b));
  return out;
}

bool processGone(int pid) {
  std::ifstream stat("/proc/" + std::to_string(pid) + "/stat");
  if (!stat) return true;
  std::string line;
  std::getline(stat, line);
  const auto close = line.rfind(')');
  return close != std::string::npos && close + 2 < line.size() && (line[close + 2] == 'Z' || line[close + 2] == 'X');
}

std::set<std::string> devShm() {
  std::set<std::string> out;
  if (fs::is_directory("/dev/shm"))
    for (const auto& e : fs::directory_iterator("/dev/shm")) out.insert(e.path().filename().string());
  return out;
}

RobotCarDatasetOptions robotcarOptions(data::SampleMode mode) {
  RobotCarDatasetOptions o;
  o.root = test::synthSmall() / "robotcar";
  o.map = test::synthSmall() / "world" / "satellite.tif";
  o.split = mode == data::SampleMode::kTrain ? "training" : "test1";
  o.sampler.mode = mode;
  o.sampler.patch_size = 256;
  o.sampler.seed = 5;
  o.ground_width = 96;
  o.ground_height = 64;
  o.format.storage = Storage::kUInt8;  // the patch bytes compare with cvml-sample's PNGs
  return o;
}

}  // namespace

TEST_CASE("loader: batches are byte-identical for 0, 1, 2 and 4 workers, and another seed differs") {
  const auto ds = std::make_shared<CountingDataset>(53);
  LoaderOptions o;
  o.batch_size = 4;
  o.seed = 9;
  std::vector<std::vector<std::vector<std::uint8_t>>> runs;
  for (int w : {0, 1, 2, 4}) {
    o.workers = w;
    Loader l(ds, o);
    CHECK(l.batchesPerEpoch() == 13);  // 53 / 4 with drop_last
    auto e0 = epochBytes(l, 0), e1 = epochBytes(l, 1);
    CHECK(e0 != e1);  // a new permutation and new per-sample draws each epoch
    e0.insert(e0.end(), e1.begin(), e1.end());
    runs.push_back(e0);
  }
  for (std::size_t r = 1; r < runs.size(); ++r) CHECK(runs[r] == runs[0]);
  o.seed = 10;
  o.workers = 2;
  Loader other(ds, o);
  CHECK(epochBytes(other, 0) != std::vector<std::vector<std::uint8_t>>(runs[0].begin(), runs[0].begin() + 13));
}

TEST_CASE("loader: an epoch visits a permutation, with drop_last and rank sharding") {
  const auto ds = std::make_shared<CountingDataset>(23);
  LoaderOptions o;
  o.workers = 2;
  o.batch_size = 5;
  o.drop_last = false;
  {
    Loader l(ds, o);
    REQUIRE(l.batchesPerEpoch() == 5);
    std::vector<std::int64_t> seen;
    int last_size = 0;
    while (auto b = l.next()) {
      const auto* idx = b->as<std::int64_t>("idx");
      for (int i = 0; i < b->size; ++i) {
        CHECK(idx[i] == b->samples[static_cast<std::size_t>(i)]);
        seen.push_back(idx[i]);
      }
      CHECK(b->samples == batchIndices(23, o, 0, b->index));
      last_size = b->size;
    }
    CHECK(last_size == 3);
    std::vector<std::int64_t> sorted = seen;
    std::sort(sorted.begin(), sorted.end());
    std::vector<std::int64_t> all(23);
    std::iota(all.begin(), all.end(), 0);
    CHECK(sorted == all);
    CHECK(seen != all);  // shuffled
  }
  // Two ranks: disjoint, each floor(23 / 2) = 11 samples.
  o.world_size = 2;
  std::set<std::int64_t> ranks[2];
  for (int r = 0; r < 2; ++r) {
    o.rank = r;
    Loader l(ds, o);
    while (auto b = l.next())
      for (auto i : b->samples) ranks[r].insert(i);
    CHECK(ranks[r].size() == 11);
  }
  for (auto i : ranks[0]) CHECK(ranks[1].count(i) == 0);
}

TEST_CASE("loader: batch fields point into the shared region and slots come back") {
  const auto ds = std::make_shared<CountingDataset>(40);
  LoaderOptions o;
  o.workers = 2;
  o.batch_size = 4;
  o.prefetch = 1;
  o.extra_slots = 1;  // 3 slots in all
  Loader l(ds, o);
  std::vector<Batch> held;
  for (int i = 0; i < 3; ++i) {
    auto b = l.next();
    REQUIRE(b);
    for (void* p : b->data) {
      CHECK(static_cast<const std::uint8_t*>(p) >= l.regionBegin());
      CHECK(static_cast<const std::uint8_t*>(p) < l.regionEnd());
    }
    held.push_back(*b);
  }
  // Every slot is held by the caller: a clear error, not a hang.
  CHECK_THROWS_WITH(l.next(), Catch::Contains("batch slots are held by the caller"));
  held.clear();
  l.start({0, 3});
  std::size_t n = 0;
  while (auto b = l.next()) ++n;  // slots recycle once released
  CHECK(n == 7);
}

TEST_CASE("loader: a worker process runs OpenCV on one thread, the parent keeps its own setting") {
  // What a sample sees after an OpenCV call that splits its rows across cv::getNumThreads()
  // threads when it may (the VIGOR panorama's 2048 x 1024 -> 640 x 320 INTER_AREA resize).
  class ThreadsDataset : public Dataset {
   public:
    std::size_t size() const override { return 4; }
    std::vector<FieldSpec> fields() const override {
      return {{"cv_threads", DType::kInt64, {1}}, {"tasks", DType::kInt64, {1}}};
    }
    void sample(const SampleContext&, const SampleOut& out) override {
      const cv::Mat big(1024, 2048, CV_8UC3, cv::Scalar(10, 20, 30));
      cv::Mat small;
      cv::resize(big, small, cv::Size(640, 320), 0, 0, cv::INTER_AREA);
      out.as<std::int64_t>(0)[0] = cv::getNumThreads();
      const fs::directory_iterator tasks("/proc/self/task");  // one entry per thread of this process
      out.as<std::int64_t>(1)[0] = std::distance(fs::begin(tasks), fs::end(tasks));
    }
  };
  const auto ds = std::make_shared<ThreadsDataset>();
  LoaderOptions o;
  o.batch_size = 2;
  for (int w : {1, 2}) {
    o.workers = w;
    Loader l(ds, o);
    while (auto b = l.next())
      for (int i = 0; i < b->size; ++i) {
        CHECK(b->as<std::int64_t>("cv_threads")[i] == 1);
        CHECK(b->as<std::int64_t>("tasks")[i] == 1);  // no pool started beside the worker's thread
      }
  }
  // W = 0 runs in this process, with whatever it set (OpenCV's default here: the cores).
  const int parent = cv::getNumThreads();
  o.workers = 0;
  Loader l(ds, o);
  const auto b = l.next();
  REQUIRE(b);
  CHECK(b->as<std::int64_t>("cv_threads")[0] == parent);
  CHECK(cv::getNumThreads() == parent);
  if (std::thread::hardware_concurrency() < 2) WARN("one core: a worker's default pool would be one thread too");
}

TEST_CASE("loader: resuming from a saved position continues the same stream") {
  const auto ds = std::make_shared<CountingDataset>(61);
  LoaderOptions o;
  o.workers = 2;
  o.batch_size = 3;
  std::vector<std::vector<std::uint8_t>> full;
  Position saved;
  {
    Loader l(ds, o);
    for (int e = 0; e < 2; ++e) {
      l.start({static_cast<std::uint64_t>(e), 0});
      while (auto b = l.next()) {
        full.push_back(bytesOf(*b));
        if (e == 1 && b->index == 6) saved = l.position();
      }
    }
  }
  REQUIRE(saved.epoch == 1);
  REQUIRE(saved.batch == 7);
  Loader resumed(ds, o);
  resumed.start(saved);
  std::size_t k = 20 + 7;  // 20 batches in epoch 0, then batch 7 of epoch 1
  while (auto b = resumed.next()) CHECK(bytesOf(*b) == full.at(k++));
  CHECK(k == full.size());
}

TEST_CASE("loader: a killed worker is an error naming it and its sample within 2 s") {
  const auto ds = std::make_shared<CountingDataset>(200, 40);
  LoaderOptions o;
  o.workers = 2;
  o.batch_size = 4;
  Loader l(ds, o);
  REQUIRE(l.next());
  const int victim = l.workerPids()[1];
  std::this_thread::sleep_for(std::chrono::milliseconds(60));  // mid-batch: 4 samples of 40 ms
  const auto t0 = std::chrono::steady_clock::now();
  kill(victim, SIGKILL);
  std::string message;
  try {
    for (int i = 0; i < 100; ++i) l.next();
  } catch (const Error& e) {
    message = e.what();
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  CHECK(s < 2.0);
  CHECK_THAT(message,
             Catch::StartsWith("loader: worker 1 (pid " + std::to_string(victim) + ") was killed by signal 9"));
  CHECK_THAT(message, Catch::Contains("while loading sample "));
}

TEST_CASE("loader: a killed or interrupted parent leaves no worker and nothing in /dev/shm") {
  for (int sig : {SIGKILL, SIGINT, SIGTERM}) {
    const auto before = devShm();
    int fds[2];
    REQUIRE(pipe(fds) == 0);
    const pid_t child = fork();
    REQUIRE(child >= 0);
    if (child == 0) {
      close(fds[0]);
      try {
        LoaderOptions o;
        o.workers = 2;
        o.batch_size = 2;
        Loader l(std::make_shared<CountingDataset>(1000, 20), o);
        const auto pids = l.workerPids();
        (void)!write(fds[1], pids.data(), pids.size() * sizeof(int));
        for (;;)
          if (!l.next()) l.start({l.position().epoch + 1, 0});
      } catch (...) {
      }
      _exit(3);
    }
    close(fds[1]);
    int pids[2] = {0, 0};
    REQUIRE(read(fds[0], pids, sizeof pids) == static_cast<ssize_t>(sizeof pids));
    close(fds[0]);
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    kill(child, sig);
    int status = 0;
    waitpid(child, &status, 0);
    CHECK(WIFSIGNALED(status));
    bool gone = false;
    for (int i = 0; i < 200 && !gone; ++i) {
      gone = processGone(pids[0]) && processGone(pids[1]);
      if (!gone) std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    INFO("signal " << sig);
    CHECK(gone);
    CHECK(devShm() == before);
  }
}

TEST_CASE("loader: a sample that fails names its file, and skip_bad substitutes and counts") {
  const auto ds = std::make_shared<CountingDataset>(30, 0, std::set<std::size_t>{7, 19});
  LoaderOptions o;
  o.batch_size = 5;
  for (int w : {0, 2}) {
    o.workers = w;
    o.skip_bad = false;
    {
      Loader l(ds, o);
      std::string message;
      try {
        while (l.next()) {
        }
      } catch (const Error& e) {
        message = e.what();
      }
      CHECK_THAT(message,
                 Catch::Contains("images/7.jpg: cannot decode") || Catch::Contains("images/19.jpg: cannot decode"));
    }
    o.skip_bad = true;
    Loader l(ds, o);
    std::set<std::int64_t> seen;
    while (auto b = l.next())
      for (auto i : b->samples) seen.insert(i);
    CHECK(l.stats().skipped == 2);
    CHECK(seen.count(7) == 0);
    CHECK(seen.count(19) == 0);
  }
}

TEST_CASE("loader: shared memory beyond what the machine has is refused before any work") {
  class Huge : public CountingDataset {
   public:
    Huge() : CountingDataset(10) {}
    std::vector<FieldSpec> fields() const override { return {{"x", DType::kFloat32, {1 << 20, 1 << 10}}}; }
  };
  LoaderOptions o;
  o.workers = 2;
  o.batch_size = 8;
  CHECK_THROWS_WITH(Loader(std::make_shared<Huge>(), o),
                    Catch::StartsWith("loader: the loader's 6 batch slots (32768.0 MiB each) need") &&
                        Catch::Contains("of shared memory but only"));
}

TEST_CASE("loader: Gaussian target sums to 1 and peaks at the camera, and the normalisation coefficients") {
  std::vector<float> t(64 * 64);
  gaussianTarget(t.data(), 64, 20.5, 40.5, 2.0);  // the centre of cell (row 40, col 20)
  double sum = 0;
  for (float v : t) sum += v;
  CHECK(sum == Approx(1.0).epsilon(1e-5));
  const auto peak = std::max_element(t.begin(), t.end()) - t.begin();
  CHECK(peak == 40 * 64 + 20);
  // Closed form: the ratio of neighbouring cells is exp(-1 / (2 sigma^2)) at distance 1.
  CHECK(t[40 * 64 + 21] / t[40 * 64 + 20] == Approx(std::exp(-1.0 / 8.0)).epsilon(1e-5));
  CHECK(defaultTargetSigma(512) == 4.0);
  CHECK(defaultTargetSigma(256) == 2.0);

  // A narrow sigma with the camera outside the grid (a semi-positive's, or train.target_sigma_px
  // well below 1 px): every exp(-d^2 / 2 sigma^2) underflows in double (d >= 30.5 px, sigma
  // 0.25 px: exp(-7442)), but the target is still the normalised Gaussian: all its mass on the
  // row and column nearest the camera, in the closed-form ratios of the cells beside them.
  gaussianTarget(t.data(), 64, -30.0, 10.3, 0.25);  // 30 px left of column 0; row 10's centre is 10.5
  sum = 0;
  int non_finite = 0;
  for (float v : t) {
    non_finite += !std::isfinite(v);
    sum += v;
  }
  CHECK(non_finite == 0);
  CHECK(sum == Approx(1.0).epsilon(1e-5));
  const auto outside_peak = std::max_element(t.begin(), t.end()) - t.begin();
  CHECK(outside_peak == 10 * 64 + 0);
  // Column 1 against column 0: exp(-((31.5^2 - 30.5^2)) / (2 * 0.0625)) = exp(-496): 0 in float.
  CHECK(t[10 * 64 + 1] == 0.0f);
  // Rows 9 and 11 against 10 (their centres 0.8, 1.2 and 0.2 px from y = 10.3):
  CHECK(t[11 * 64] / t[10 * 64] == Approx(std::exp(-(1.2 * 1.2 - 0.2 * 0.2) / 0.125)).epsilon(1e-4));
  CHECK(t[9 * 64] / t[10 * 64] == Approx(std::exp(-(0.8 * 0.8 - 0.2 * 0.2) / 0.125)).epsilon(1e-4));
  // The same target as the direct formula where that does not underflow (sigma 2, inside):
  gaussianTarget(t.data(), 64, 33.7, 12.2, 2.0);
  std::vector<double> direct(64 * 64);
  double dsum = 0;
  for (int i = 0; i < 64; ++i)
    for (int j = 0; j < 64; ++j)
      dsum += direct[i * 64 + j] =
          std::exp(-((j + 0.5 - 33.7) * (j + 0.5 - 33.7) + (i + 0.5 - 12.2) * (i + 0.5 - 12.2)) / 8.0);
  double worst = 0;
  for (int c = 0; c < 64 * 64; ++c) worst = std::max(worst, std::abs(t[c] - direct[c] / dsum));
  CHECK(worst < 1e-8);  // the peak is ~0.04

  const std::uint8_t rgb[6] = {255, 0, 128, 10, 20, 30};
  float out[6];
  storeImage(rgb, 2, 1, {Storage::kFloat32, Normalization::kImageNet}, out);
  CHECK(out[0] == Approx((1.0 - 0.485) / 0.229));          // R plane, pixel 0
  CHECK(out[1] == Approx((10 / 255.0 - 0.485) / 0.229));   // R plane, pixel 1
  CHECK(out[4] == Approx((128 / 255.0 - 0.406) / 0.225));  // B plane, pixel 0
  storeImage(rgb, 2, 1, {Storage::kFloat32, Normalization::kCaffeBgr}, out);
  CHECK(out[0] == Approx(128 - 103.939));  // B first
  CHECK(out[5] == Approx(10 - 123.68));    // R last
}

TEST_CASE("loader: decodeInto matches OpenCV and rejects a truncated JPEG with its name") {
  cv::Mat img(120, 200, CV_8UC3);
  cv::randu(img, 0, 255);
  cv::GaussianBlur(img, img, cv::Size(0, 0), 3);
  REQUIRE(cv::imwrite("a.jpg", img, {cv::IMWRITE_JPEG_QUALITY, 95}));
  REQUIRE(cv::imwrite("a.png", img));
  std::vector<std::uint8_t> rgb(200 * 120 * 3);
  for (const char* name : {"a.jpg", "a.png"}) {
    data::decodeInto(name, rgb.data(), 200, 120, "test");
    cv::Mat ref = cv::imread(name), ref_rgb;
    cv::cvtColor(ref, ref_rgb, cv::COLOR_BGR2RGB);
    int maxdiff = 0;
    for (std::size_t i = 0; i < rgb.size(); ++i) maxdiff = std::max(maxdiff, std::abs(rgb[i] - ref_rgb.data[i]));
    INFO(name);
    CHECK(maxdiff <= 2);  // libjpeg-turbo both sides; IDCT/upsampling choices may differ by a DN
  }
  // Downscaled decode (DCT scaling + area) stays close to a full decode + area resize.
  std::vector<std::uint8_t> small(50 * 30 * 3);
  data::decodeInto("a.jpg", small.data(), 50, 30, "test");
  cv::Mat full = cv::imread("a.png"), full_small, ref_rgb;
  cv::resize(full, full_small, cv::Size(50, 30), 0, 0, cv::INTER_AREA);
  cv::cvtColor(full_small, ref_rgb, cv::COLOR_BGR2RGB);
  double mad = 0;
  for (std::size_t i = 0; i < small.size(); ++i) mad += std::abs(small[i] - ref_rgb.data[i]);
  CHECK(mad / small.size() < 2.0);

  const std::string bytes = readFile("a.jpg", "test");
  std::ofstream("cut.jpg", std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size() / 2));
  CHECK_THROWS_WITH(data::decodeInto("cut.jpg", rgb.data(), 200, 120, "loader"),
                    Catch::StartsWith("loader: cut.jpg: cannot decode (corrupt JPEG data"));
  std::ofstream("empty.png").close();
  CHECK_THROWS_WITH(data::decodeInto("empty.png", rgb.data(), 200, 120, "loader"),
                    Catch::Equals("loader: empty.png: cannot decode (empty file)"));

  // Decompression bombs: the same files with headers that claim 60000 x 60000 px are refused from
  // the header, before a 10 GB buffer is allocated.
  const auto claim = [](std::string b, std::size_t at_h, std::size_t at_w, int n) {
    for (int k = 0; k < n; ++k) {
      b[at_h + k] = static_cast<char>((60000 >> (8 * (n - 1 - k))) & 0xFF);
      b[at_w + k] = static_cast<char>((60000 >> (8 * (n - 1 - k))) & 0xFF);
    }
    return b;
  };
  const std::string png = readFile("a.png", "test");
  REQUIRE(png.compare(12, 4, "IHDR") == 0);
  std::ofstream("bomb.png", std::ios::binary) << claim(png, 20, 16, 4);  // IHDR: width, height (big-endian)
  const std::size_t sof = bytes.find("\xFF\xC0");
  REQUIRE(sof != std::string::npos);
  std::ofstream("bomb.jpg", std::ios::binary)
      << claim(bytes, sof + 5, sof + 7, 2);  // SOF0: length, precision, height, width
  for (const char* name : {"bomb.png", "bomb.jpg"})
    CHECK_THROWS_WITH(
        data::decodeInto(name, rgb.data(), 200, 120, "loader"),
        Catch::Equals(std::string("loader: ") + name + ": the header claims 60000 x 60000 px, more than the " +
                      formatDouble(data::kMaxDecodePixels) +
                      " px an image may have here (a corrupt header or a decompression bomb)"));
}

TEST_CASE("loader: RobotCar batches agree with cvml-sample (train and test modes) for any worker count") {
  for (auto mode : {data::SampleMode::kTrain, data::SampleMode::kTest}) {
    const auto opts = robotcarOptions(mode);
    const std::string mode_name = mode == data::SampleMode::kTrain ? "train" : "test";
    const auto r = test::runCommand((test::toolsDir() / "cvml-sample").string() + " --split robotcar --root " +
                                    opts.root.string() + " --map " + opts.map.string() + " --splits " + opts.split +
                                    " --mode " + mode_name + " --resize 256 --seed 5 --quiet -o out_" + mode_name);
    REQUIRE(r.exit_code == 0);
    const auto rows = readLines("out_" + mode_name + "/" + opts.split + "/manifest.csv", "test");
    REQUIRE(rows.size() > 10);
    std::vector<std::string> header = cvml::parseCsvRecord(rows[0], "test", "csv");
    const auto col = [&](const std::string& n) {
      return static_cast<std::size_t>(std::find(header.begin(), header.end(), n) - header.begin());
    };
    const auto ds = std::make_shared<RobotCarDataset>(opts);
    REQUIRE(ds->size() == rows.size() - 1);
    LoaderOptions lo;
    lo.batch_size = 4;
    lo.shuffle = false;
    lo.drop_last = false;
    std::vector<std::vector<std::uint8_t>> reference;
    for (int w : {0, 2}) {
      lo.workers = w;
      Loader l(ds, lo);
      std::vector<std::vector<std::uint8_t>> got;
      std::size_t checked = 0;
      while (auto b = l.next()) {
        got.push_back(bytesOf(*b));
        const float* cam = b->as<float>("cam");
        const float* heading = b->as<float>("heading");
        const std::uint8_t* sat = b->as<std::uint8_t>("satellite");
        for (int i = 0; i < b->size; ++i) {
          const auto f = cvml::parseCsvRecord(rows[static_cast<std::size_t>(b->samples[i]) + 1], "test", "csv");
          CHECK(cam[2 * i] == Approx(std::stod(f[col("cam_x")])).margin(1e-3));
          CHECK(cam[2 * i + 1] == Approx(std::stod(f[col("cam_y")])).margin(1e-3));
          CHECK(heading[i] == Approx(std::stod(f[col("heading_deg")])).margin(1e-4));
          // The patch pixels are cvml-sample's: same warp code, same bytes.
          const cv::Mat png = cv::imread("out_" + mode_name + "/" + opts.split + "/" + f[col("patch")]);
          cv::Mat rgb;
          cv::cvtColor(png, rgb, cv::COLOR_BGR2RGB);
          CHECK(std::memcmp(rgb.data, sat + static_cast<std::size_t>(i) * 256 * 256 * 3, 256 * 256 * 3) == 0);
          ++checked;
        }
      }
      CHECK(checked == ds->size());
      if (w == 0)
        reference = got;
      else
        CHECK(got == reference);
    }
    if (mode == data::SampleMode::kTrain) {
      // Epoch 1 draws new offsets: the camera moves.
      lo.workers = 0;
      Loader l(ds, lo);
      l.start({1, 0});
      const auto b = l.next();
      const auto f = cvml::parseCsvRecord(rows[1], "test", "csv");
      CHECK(std::abs(b->as<float>("cam")[0] - std::stod(f[col("cam_x")])) > 1e-3);
    }
  }
}

TEST_CASE("loader: VIGOR batches agree with cvml-sample's manifest, and orientation shifts") {
  const fs::path root = test::synthSmall() / "vigor";
  const auto r = test::runCommand((test::toolsDir() / "cvml-sample").string() + " --split vigor --root " +
                                  root.string() + " --resize 256 --quiet -o vs");
  REQUIRE(r.exit_code == 0);
  VigorDatasetOptions o;
  o.root = root;
  o.split = root / "splits" / "NewYork" / "same_area_balanced_test__corrected.txt";
  o.city = "NewYork";
  o.satellite_size = 256;
  o.pano_width = 256;
  o.pano_height = 128;
  const auto ds = std::make_shared<VigorDataset>(o);
  // cvml-sample lists per line: the positive first, then the 3 semi-positives.
  const auto rows = readLines("vs/NewYork/manifest.csv", "test");
  std::map<std::string, std::vector<std::string>> positive;
  for (std::size_t i = 1; i < rows.size(); ++i) {
    const auto f = cvml::parseCsvRecord(rows[i], "test", "csv");
    if (f[2] == "positive") positive[f[0]] = f;
  }
  LoaderOptions lo;
  lo.batch_size = 5;
  lo.drop_last = false;
  lo.workers = 2;
  Loader l(ds, lo);
  std::size_t n = 0;
  while (auto b = l.next()) {
    for (int i = 0; i < b->size; ++i) {
      const auto& e = ds->entries()[static_cast<std::size_t>(b->samples[i])];
      const auto& f = positive.at(e.line.panorama);
      CHECK(b->as<float>("cam")[2 * i] == Approx(std::stod(f[3])).margin(1e-3));
      CHECK(b->as<float>("cam")[2 * i + 1] == Approx(std::stod(f[4])).margin(1e-3));
      CHECK(b->as<float>("mpp")[i] == Approx(std::stod(f[5])).epsilon(1e-6));
      CHECK(b->as<float>("heading")[i] == 0.0f);
      ++n;
    }
  }
  CHECK(n == ds->size());
  // The labels' metres per pixel: the corrected per-city value, or VIGOR's original one for all.
  CHECK(ds->entries().at(0).mpp640 == cvml::data::findVigorCity("NewYork")->metres_per_pixel);
  VigorDatasetOptions original = o;
  original.labels = cvml::data::VigorLabels::kOriginal;
  CHECK(VigorDataset(original).entries().at(0).mpp640 == cvml::data::kVigorOriginalMetresPerPixel);

  // Orientation test: 16 samples per line, panorama shifted by k * 22.5 deg (16 px at 256 wide).
  o.orientations = true;
  o.format.storage = Storage::kUInt8;
  VigorDataset od(o);
  REQUIRE(od.size() == 16 * ds->size());
  od.attach(nullptr, 0);
  const auto fields = od.fields();
  std::vector<std::vector<std::uint8_t>> buf;
  for (const auto& f : fields) buf.emplace_back(f.bytes());
  SampleOut out;
  for (auto& b : buf) out.field.push_back(b.data());
  SampleContext ctx;
  ctx.index = 0;
  od.sample(ctx, out);
  const std::vector<std::uint8_t> k0 = buf[0];
  ctx.index = 3;  // k = 3: 67.5 deg = 48 columns
  od.sample(ctx, out);
  CHECK(*reinterpret_cast<std::int64_t*>(buf[6].data()) == 3);
  CHECK(*reinterpret_cast<float*>(buf[4].data()) == Approx(360 - 67.5));
  for (int row : {0, 64, 127})
    for (int c = 0; c < 256; ++c)
      for (int ch = 0; ch < 3; ++ch)
        REQUIRE(buf[0][(row * 256 + (c + 48) % 256) * 3 + ch] == k0[(row * 256 + c) * 3 + ch]);
}

namespace {

// The synthetic New York test split at the given sizes, uint8 images (what the tests compare).
VigorDatasetOptions synthVigorTest(int satellite, int pano_width, int pano_height) {
  const fs::path root = test::synthSmall() / "vigor";
  VigorDatasetOptions o;
  o.root = root;
  o.split = root / "splits" / "NewYork" / "same_area_balanced_test__corrected.txt";
  o.city = "NewYork";
  o.satellite_size = satellite;
  o.pano_width = pano_width;
  o.pano_height = pano_height;
  o.format.storage = Storage::kUInt8;
  return o;
}

// One VIGOR sample's fields, by name, from a dataset attached in this process (uint8 storage).
struct OneSample {
  std::vector<std::vector<std::uint8_t>> buf;
  std::map<std::string, std::size_t> at;
  explicit OneSample(VigorDataset& ds, std::size_t index, std::uint64_t epoch) {
    const auto fields = ds.fields();
    SampleOut out;
    for (std::size_t f = 0; f < fields.size(); ++f) {
      buf.emplace_back(fields[f].bytes());
      at[fields[f].name] = f;
    }
    for (auto& b : buf) out.field.push_back(b.data());
    SampleContext ctx;
    ctx.index = index;
    ctx.epoch = epoch;
    ds.sample(ctx, out);
  }
  const std::uint8_t* image(const std::string& name) const { return buf[at.at(name)].data(); }
  template <class T>
  T value(const std::string& name, int i = 0) const {
    return reinterpret_cast<const T*>(buf[at.at(name)].data())[i];
  }
};

// The test's own statement of the 8 symmetries as point maps of the S x S pixel-corner frame:
// mirror x -> S - x first, then q clockwise quarter turns (x, y) -> (S - y, x).
Vec2 symmetry(Vec2 p, bool mirror, int q, double size) {
  if (mirror) p.x = size - p.x;
  for (int t = 0; t < q; ++t) p = Vec2{size - p.y, p.x};
  return p;
}
// Compass bearing (deg, clockwise from image-up) of a direction in image coordinates (y down).
double bearingOf(Vec2 d) {
  return std::atan2(d.x, -d.y) * 180 / 3.14159265358979323846;
}
double angleDiff(double a, double b) {
  return std::fabs(std::remainder(a - b, 360.0));
}

}  // namespace

TEST_CASE("loader: VIGOR dihedral augmentation keeps panorama bearings, satellite image and camera consistent") {
  const VigorDatasetOptions o = synthVigorTest(96, 128, 64);
  VigorDataset plain(o);
  VigorDatasetOptions ao = o;
  ao.augment = VigorAugment::kDihedral;
  VigorDataset aug(ao);
  plain.attach(nullptr, 0);
  aug.attach(nullptr, 0);
  const int S = o.satellite_size, W = o.pano_width, H = o.pano_height;
  std::set<std::pair<bool, int>> seen;
  std::size_t checked_columns = 0, columns = 0;
  const std::size_t n = std::min<std::size_t>(plain.size(), 24);
  for (std::size_t i = 0; i < n; ++i)
    for (std::uint64_t epoch = 0; epoch < 2; ++epoch) {
      const OneSample a(plain, i, epoch), b(aug, i, epoch);
      // Which symmetry: the one whose point map carries every satellite pixel centre onto its copy.
      int found = 0;
      bool mirror = false;
      int q = 0;
      for (int m = 0; m < 2; ++m)
        for (int t = 0; t < 4; ++t) {
          bool same = true;
          for (int y = 0; y < S && same; ++y)
            for (int x = 0; x < S && same; ++x) {
              const Vec2 to = symmetry({x + 0.5, y + 0.5}, m == 1, t, S);
              const int tx = static_cast<int>(std::floor(to.x)), ty = static_cast<int>(std::floor(to.y));
              same =
                  std::memcmp(a.image("satellite") + (y * S + x) * 3, b.image("satellite") + (ty * S + tx) * 3, 3) == 0;
            }
          if (same) ++found, mirror = m == 1, q = t;
        }
      REQUIRE(found >= 1);  // more than one only for a symmetric image, which a rendered city is not
      CHECK(found == 1);
      seen.insert({mirror, q});
      // The camera moves with the image, and the target peaks there.
      const Vec2 cam_a{a.value<float>("cam", 0), a.value<float>("cam", 1)};
      const Vec2 cam_b{b.value<float>("cam", 0), b.value<float>("cam", 1)};
      const Vec2 want = symmetry(cam_a, mirror, q, S);
      CHECK(cam_b.x == Approx(want.x).margin(1e-4));
      CHECK(cam_b.y == Approx(want.y).margin(1e-4));
      const float* target = reinterpret_cast<const float*>(b.image("target"));
      const auto peak = std::max_element(target, target + S * S) - target;
      CHECK(std::abs(static_cast<double>(peak % S) + 0.5 - cam_b.x) <= 1.0);
      CHECK(std::abs(static_cast<double>(peak / S) + 0.5 - cam_b.y) <= 1.0);
      CHECK(b.value<float>("heading") == 0.0f);
      // Panorama: column c sees bearing ((c + 0.5) / W - 0.5) * 360 (the renderer's convention). A
      // column of the augmented panorama that equals exactly one column c0 of the plain one must
      // look along the image bearing that c0's direction has after the symmetry.
      for (int c = 0; c < W; ++c) {
        ++columns;
        int match = -1, matches = 0;
        for (int c0 = 0; c0 < W; ++c0) {
          bool same = true;
          for (int r = 0; r < H && same; ++r)
            same = std::memcmp(a.image("ground") + (r * W + c0) * 3, b.image("ground") + (r * W + c) * 3, 3) == 0;
          if (same) ++matches, match = c0;
        }
        if (matches != 1) continue;
        ++checked_columns;
        const double b0 = ((match + 0.5) / W - 0.5) * 360 * 3.14159265358979323846 / 180;
        const Vec2 ahead = symmetry(cam_a + Vec2{10 * std::sin(b0), -10 * std::cos(b0)}, mirror, q, S);
        const double want_bearing = bearingOf(ahead - want);
        INFO("sample " << i << " epoch " << epoch << " mirror " << mirror << " turns " << q << " column " << c);
        REQUIRE(angleDiff(((c + 0.5) / W - 0.5) * 360, want_bearing) < 1e-6);
      }
      // Same (seed, epoch, index), same sample.
      const OneSample again(aug, i, epoch);
      CHECK(again.buf == b.buf);
    }
  CHECK(seen.size() == 8);                 // every symmetry drawn among 48 samples
  CHECK(checked_columns > 0.9 * columns);  // the column test is not vacuous
  // Mirror-only never turns; orientation tests and a width not divisible by 4 are refused.
  VigorDatasetOptions mo = o;
  mo.augment = VigorAugment::kMirror;
  VigorDataset mirror_only(mo);
  mirror_only.attach(nullptr, 0);
  for (std::size_t i = 0; i < 8; ++i) {
    const OneSample a(plain, i, 0), b(mirror_only, i, 0);
    const Vec2 cam_a{a.value<float>("cam", 0), a.value<float>("cam", 1)};
    CHECK(b.value<float>("cam", 1) == Approx(cam_a.y).margin(1e-4));
  }
  VigorDatasetOptions bad = ao;
  bad.orientations = true;
  CHECK_THROWS_WITH(VigorDataset(bad), Catch::Contains("augmentation is for training"));
  bad = ao;
  bad.pano_width = 130;
  CHECK_THROWS_WITH(VigorDataset(bad), Catch::Contains("must be divisible by 4"));
}

TEST_CASE("loader: target_subpixels k puts the target on k S x k S cells of 1/k px, both datasets") {
  // For a heat map finer than the satellite image (the trainer's model.output_subpixels): the
  // same Gaussian, sigma in satellite pixels, sampled at the centres of cells 1/k px wide. Read
  // back from each sample: the field's shape, the sum, the peak in the cell holding k * cam, and
  // sigma from the peak's row (log(t[c-1] t[c+1] / t[c]^2) = -1 / sigma_cells^2 whatever the
  // camera's offset in its cell): k * sigma cells, i.e. the k = 1 sample's sigma in pixels.
  const auto check = [](const std::shared_ptr<Dataset>& ds, int S, int k, double sigma_px) {
    const auto fields = ds->fields();
    REQUIRE(fields[2].name == "target");
    REQUIRE(fields[2].shape == std::vector<std::int64_t>{S * k, S * k});
    LoaderOptions lo;
    lo.batch_size = 1;
    lo.shuffle = false;
    lo.workers = 0;
    Loader l(ds, lo);
    int seen = 0;
    while (auto b = l.next()) {
      if (seen == 6) break;
      const float* t = b->as<float>("target");
      const float* cam = b->as<float>("cam");
      const int n = S * k, col = static_cast<int>(std::floor(cam[0] * k)),
                row = static_cast<int>(std::floor(cam[1] * k));
      if (col < 1 || row < 0 || col + 1 >= n || row >= n) continue;  // the test needs the camera inside, off the edge
      double sum = 0;
      for (int c = 0; c < n * n; ++c) sum += t[c];
      INFO("k " << k << " camera (" << cam[0] << ", " << cam[1] << ") px");
      CHECK(sum == Approx(1.0).epsilon(1e-5));
      // The peak (a camera on a cell boundary, k cam whole, ties its two cells: the one above it counts).
      CHECK(t[static_cast<std::ptrdiff_t>(row) * n + col] >= *std::max_element(t, t + n * n) * (1 - 1e-6));
      const float* r = t + static_cast<std::ptrdiff_t>(row) * n + col;
      CHECK(1 / std::sqrt(-std::log(double(r[-1]) * r[1] / (double(r[0]) * r[0]))) ==
            Approx(k * sigma_px).epsilon(1e-3));
      ++seen;
    }
    CHECK(seen == 6);
  };
  for (int k : {1, 2, 4}) {
    auto ro = robotcarOptions(data::SampleMode::kTest);
    ro.target_subpixels = k;
    check(std::make_shared<RobotCarDataset>(ro), 256, k, defaultTargetSigma(256));
    VigorDatasetOptions vo = synthVigorTest(96, 128, 64);
    vo.target_subpixels = k;
    vo.target_sigma_px = 1.5;
    check(std::make_shared<VigorDataset>(vo), vo.satellite_size, k, 1.5);
  }
  for (int bad : {0, kMaxTargetSubpixels + 1}) {
    VigorDatasetOptions vo = synthVigorTest(96, 128, 64);
    vo.target_subpixels = bad;
    CHECK_THROWS_WITH(VigorDataset(vo), Catch::Contains("target_subpixels) must be within 1 .. 8"));
    auto ro = robotcarOptions(data::SampleMode::kTest);
    ro.target_subpixels = bad;
    CHECK_THROWS_WITH(RobotCarDataset(ro), Catch::Contains("target_subpixels) must be within 1 .. 8"));
  }
}

TEST_CASE("loader: the VIGOR satellite cache changes no byte and holds no more than its bound") {
  VigorDatasetOptions o = synthVigorTest(96, 128, 64);  // 27648 bytes a satellite image
  VigorDataset plain(o);
  o.satellite_cache_mb = 0.1;  // 104857 bytes: three images
  VigorDataset cached(o);
  plain.attach(nullptr, 0);
  cached.attach(nullptr, 0);
  const std::size_t n = std::min<std::size_t>(plain.size(), 12);
  std::set<std::string> images;
  for (std::size_t i = 0; i < n; ++i) {
    images.insert(plain.entries()[i].line.pairs[0].satellite);
    const OneSample want(plain, i, 0);
    for (int twice = 0; twice < 2; ++twice) CHECK(OneSample(cached, i, 0).buf == want.buf);
    const auto st = cached.cacheStats();
    CHECK(st.bytes <= 104857);
    CHECK(st.images <= 3);
    CHECK(st.bytes == st.images * 27648);
  }
  const auto st = cached.cacheStats();
  CHECK(st.hits + st.misses == 2 * n);
  CHECK(st.hits >= n);  // every second look is a hit
  CHECK(st.misses >= std::min<std::size_t>(images.size(), n));
  CHECK(plain.cacheStats().hits == 0);  // no cache, no hits
  o.satellite_cache_mb = -1;
  CHECK_THROWS_WITH(VigorDataset(o), Catch::Contains("satellite cache must be within"));
}

TEST_CASE("loader: a corrupt panorama JPEG in a VIGOR split is an error naming the file, from a worker") {
  // A private copy of the synthetic New York folder with one panorama cut in half.
  const fs::path src = test::synthSmall() / "vigor";
  fs::create_directories("vigor/NewYork");
  fs::create_directory_symlink(src / "NewYork" / "satellite", "vigor/NewYork/satellite");
  fs::copy(src / "NewYork" / "panorama", "vigor/NewYork/panorama");
  const fs::path split = src / "splits" / "NewYork" / "same_area_balanced_test__corrected.txt";
  const auto lines = data::readVigorSplitFile(split);
  const fs::path victim = fs::path("vigor/NewYork/panorama") / lines.at(5).panorama;
  const std::string bytes = readFile(victim, "test");
  std::ofstream(victim, std::ios::binary | std::ios::trunc)
      .write(bytes.data(), static_cast<std::streamsize>(bytes.size() / 2));
  VigorDatasetOptions o;
  o.root = "vigor";
  o.split = split;
  o.city = "NewYork";
  o.satellite_size = 128;
  o.pano_width = 256;
  o.pano_height = 128;
  LoaderOptions lo;
  lo.workers = 2;
  lo.batch_size = 4;
  std::string message;
  try {
    Loader l(std::make_shared<VigorDataset>(o), lo);
    while (l.next()) {
    }
  } catch (const Error& e) {
    message = e.what();
  }
  CHECK_THAT(message, Catch::StartsWith("loader: worker "));
  CHECK_THAT(message, Catch::Contains("sample 5 "));
  CHECK_THAT(message, Catch::Contains(victim.string() + ": cannot decode (corrupt JPEG data"));
}
