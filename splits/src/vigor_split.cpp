#include "cvml/splits/vigor_split.hpp"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <set>
#include <sstream>
#include <unordered_map>
#include <unordered_set>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/hash.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/prng.hpp"
#include "cvml/common/report.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/vigor.hpp"
#include "cvml/splits/numpy_random.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace cvml::splits {

namespace {

constexpr std::uint64_t kOwnStream = 0x5eed5;

struct Sample {
  const data::VigorLine* line;
  std::string city;
};
using Part = std::vector<Sample>;

struct CityData {
  std::string name;
  double mpp = 0.0;
  std::vector<data::VigorLine> same_train, same_test, pano_label;
};

std::string labelsSuffix(Labels l) {
  return l == Labels::kCorrected ? "__corrected" : "";
}

class Reader {
 public:
  Reader(const VigorSplitOptions& o, RunReport& report, std::vector<std::string>& warnings, json& geometry)
      : o_(o), report_(report), warnings_(warnings), geometry_(geometry) {
    split_dir_ = fs::is_directory(o.root / "splits") ? o.root / "splits" : o.root;
  }

  fs::path cityDir(const std::string& city) const { return split_dir_ / city; }

  std::vector<data::VigorLine> load(const std::string& city, const std::string& stem, double mpp,
                                    const std::unordered_set<std::string>& satellites) {
    const fs::path path = cityDir(city) / (stem + labelsSuffix(o_.labels) + ".txt");
    if (!fs::is_regular_file(path)) throw Error("split", "city " + city + ": " + path.string() + " not found");
    auto lines = data::readVigorSplitFile(path);
    report_.addInput(fs::relative(path, o_.root).generic_string(), path, {{"lines", lines.size()}});
    checkGeometry(city, path, lines, mpp, satellites);
    return lines;
  }

  std::unordered_set<std::string> loadSatelliteList(const std::string& city) {
    const fs::path path = cityDir(city) / "satellite_list.txt";
    if (!fs::is_regular_file(path)) throw Error("split", "city " + city + ": " + path.string() + " not found");
    const auto names = data::readVigorSatelliteList(path);
    report_.addInput(fs::relative(path, o_.root).generic_string(), path, {{"lines", names.size()}});
    return {names.begin(), names.end()};
  }

 private:
  void violation(const std::string& msg) {
    if (!o_.lenient) throw Error("split", msg);
    if (warnings_.size() < 1000) warnings_.push_back(msg);
    log::warn("{}", msg);
  }

  void checkGeometry(const std::string& city, const fs::path& path, const std::vector<data::VigorLine>& lines,
                     double mpp, const std::unordered_set<std::string>& satellites) {
    const double limit = data::vigorPositiveLimitPx(mpp) + o_.positive_slack_px;
    std::vector<double> name_err;
    name_err.reserve(lines.size() * 4);
    double max_pos = 0;
    const fs::path image_root = o_.root / city;
    for (const auto& l : lines) {
      const std::string at = where(path, l.line);
      const auto pano = data::parseVigorPanoName(l.panorama);
      if (!pano) violation(at + ": panorama name '" + l.panorama + "' is not <panoid>,<lat>,<lon>,.jpg");
      if (o_.check_images && !fs::is_regular_file(image_root / "panorama" / l.panorama))
        throw Error("split", at + ": image " + (image_root / "panorama" / l.panorama).string() + " not found");
      for (int k = 0; k < 4; ++k) {
        const auto& p = l.pairs[k];
        if (!satellites.count(p.satellite))
          throw Error("split", at + ": satellite " + p.satellite + " is not in " +
                                   (cityDir(city) / "satellite_list.txt").string());
        if (o_.check_images && !fs::is_regular_file(image_root / "satellite" / p.satellite))
          throw Error("split", at + ": image " + (image_root / "satellite" / p.satellite).string() + " not found");
        if (k == 0) {
          const double m = std::max(std::abs(p.r), std::abs(p.c));
          max_pos = std::max(max_pos, m);
          if (m > limit)
            violation(at + ": positive " + p.satellite + " offset (" + formatDouble(p.r) + ", " + formatDouble(p.c) +
                      ") px is outside the central area (|r|, |c| <= " + formatDouble(std::round(limit * 100) / 100) +
                      " px)");
        }
        const auto sat = data::parseVigorSatelliteName(p.satellite);
        if (!sat) {
          violation(at + ": satellite name '" + p.satellite + "' is not satellite_<lat>_<lon>.png");
          continue;
        }
        if (!pano) continue;
        const data::VigorPair implied = data::offsetFromNames(pano->position, *sat, mpp);
        const double err = std::hypot(implied.r - p.r, implied.c - p.c);
        name_err.push_back(err);
        if (err > o_.name_tolerance_px)
          violation(at + ": offset of " + p.satellite + " (" + formatDouble(p.r) + ", " + formatDouble(p.c) +
                    ") disagrees with the names' lat/lon by " + formatDouble(std::round(err * 100) / 100) +
                    " px (tolerance " + formatDouble(o_.name_tolerance_px) + ")");
      }
    }
    std::sort(name_err.begin(), name_err.end());
    const auto round3 = [](double v) { return std::round(v * 1000) / 1000; };
    geometry_[fs::relative(path, o_.root).generic_string()] = {
        {"metres_per_pixel", mpp},
        {"positive_limit_px", round3(limit)},
        {"max_positive_offset_px", max_pos},
        {"names_vs_labels_median_px", name_err.empty() ? 0.0 : round3(name_err[name_err.size() / 2])},
        {"names_vs_labels_max_px", name_err.empty() ? 0.0 : round3(name_err.back())}};
  }

  const VigorSplitOptions& o_;
  RunReport& report_;
  std::vector<std::string>& warnings_;
  json& geometry_;
  fs::path split_dir_;
};

Part allOf(const std::vector<const CityData*>& cities, std::vector<data::VigorLine> CityData::*member) {
  Part out;
  for (const CityData* c : cities)
    for (const auto& l : c->*member) out.push_back({&l, c->name});
  return out;
}

// Splits `part` into (train, val) by the chosen algorithm.
std::pair<Part, Part> splitTrainVal(const Part& all, const VigorSplitOptions& o) {
  const std::size_t n = all.size();
  const auto n_val = static_cast<std::size_t>(std::ceil(o.val_fraction * static_cast<double>(n)));
  if (n < 2 || n_val == 0 || n_val >= n)
    throw Error("split", "cannot take a " + formatDouble(o.val_fraction) + " validation share of " + std::to_string(n) +
                             " training panoramas");
  Part train, val;
  if (o.algorithm == ValAlgorithm::kSeed) {
    if (o.seed > 0xffffffffULL) throw Error("split", "--compat seed needs a seed below 2^32 (NumPy's legacy seeding)");
    const TrainTestIndices idx = sklearnTrainTestSplit(n, o.val_fraction, static_cast<std::uint32_t>(o.seed));
    for (std::size_t i : idx.train) train.push_back(all[i]);
    for (std::size_t i : idx.test) val.push_back(all[i]);
  } else {
    std::vector<std::uint32_t> order(n);
    std::iota(order.begin(), order.end(), 0u);
    Pcg32 rng(o.seed, kOwnStream);
    rng.shuffle(order);
    std::vector<char> is_val(n, 0);
    for (std::size_t i = 0; i < n_val; ++i) is_val[order[i]] = 1;
    for (std::size_t i = 0; i < n; ++i) (is_val[i] ? val : train).push_back(all[i]);
  }
  return {std::move(train), std::move(val)};
}

void checkLeakage(const std::string& setting, const std::vector<std::pair<std::string, const Part*>>& parts) {
  std::unordered_map<std::string, std::pair<std::string, const Sample*>> seen;
  for (const auto& [name, part] : parts) {
    for (const Sample& s : *part) {
      const auto [it, fresh] = seen.emplace(s.line->panorama, std::make_pair(name, &s));
      if (!fresh && it->second.first != name)
        throw Error("split", setting + ": panorama " + s.line->panorama + " is in both " + it->second.first + " (" +
                                 it->second.second->city + " line " + std::to_string(it->second.second->line->line) +
                                 ") and " + name + " (" + s.city + " line " + std::to_string(s.line->line) + ")");
    }
  }
}

json countPart(const Part& part) {
  json by_city = json::object();
  for (const Sample& s : part) {
    auto& c = by_city[s.city];
    if (c.is_null()) c = {{"panoramas", 0}, {"positives", 0}, {"semi_positives", 0}};
    c["panoramas"] = c["panoramas"].get<std::size_t>() + 1;
    c["positives"] = c["positives"].get<std::size_t>() + 1;
    c["semi_positives"] = c["semi_positives"].get<std::size_t>() + 3;
  }
  return by_city;
}

void writePart(const fs::path& dir, const std::string& rel, const Part& part, SampleKinds kinds, RunReport& report) {
  std::string lines;
  std::vector<data::VigorSample> rows;
  for (const Sample& s : part) {
    lines += s.line->text;  // the line as read, unchanged
    lines += '\n';
    const int n = kinds == SampleKinds::kAll ? 4 : 1;
    for (int k = 0; k < n; ++k) {
      const auto& p = s.line->pairs[k];
      rows.push_back({s.line->panorama, p.satellite,
                      k == 0 ? data::VigorKind::kPositive : data::VigorKind::kSemiPositive, p.r, p.c, s.city, 0});
    }
  }
  const std::string samples = data::formatVigorSamplesCsv(rows);
  const std::string samples_rel = data::vigorSamplesPath(rel).generic_string();
  fs::create_directories((dir / rel).parent_path());
  writeFileAtomic(dir / rel, lines, false, "split");
  writeFileAtomic(dir / samples_rel, samples, false, "split");
  report.addOutputBytes(rel, lines, {{"lines", part.size()}});
  report.addOutputBytes(samples_rel, samples, {{"lines", std::count(samples.begin(), samples.end(), '\n') - 1}});
}

}  // namespace

void VigorSplitOptions::check() const {
  if (root.empty()) throw Error("split", "--root is required");
  if (!fs::is_directory(root)) throw Error("split", "root " + root.string() + ": not a folder");
  if (!(val_fraction > 0 && val_fraction < 1))
    throw Error("split", "--val-fraction must be in (0, 1), got " + formatDouble(val_fraction));
  if (!(positive_slack_px >= 0) || !(name_tolerance_px > 0))
    throw Error("split", "geometry tolerances must be positive");
  std::set<std::string> seen;
  for (const auto& c : cities) {
    if (!data::findVigorCity(c)) {
      std::string known;
      for (const auto& k : data::vigorCities()) known += std::string(known.empty() ? "" : ", ") + k.name;
      throw Error("split", "unknown city '" + c + "' (known: " + known + ")");
    }
    if (!seen.insert(c).second) throw Error("split", "city " + c + " is given twice");
  }
}

VigorSplitResult runVigorSplit(const VigorSplitOptions& opts) {
  VigorSplitOptions o = opts;
  if (o.cities.empty())
    for (const auto& c : data::vigorCities()) o.cities.push_back(c.name);
  o.check();
  const fs::path absolute_root = fs::absolute(o.root).lexically_normal();

  AtomicDirectory out_dir(o.output, o.overwrite, "split", "manifest.json");  // fails early on a bad -o

  RunReport report("cvml-split");
  json geometry = json::object();
  std::vector<std::string> warnings;
  Reader reader(o, report, warnings, geometry);

  const auto has = [&](const char* c) { return std::find(o.cities.begin(), o.cities.end(), c) != o.cities.end(); };
  const bool cross_area = has("NewYork") && has("Seattle") && has("SanFrancisco") && has("Chicago");
  const bool tuning = has("NewYork");

  std::vector<CityData> cities;
  cities.reserve(o.cities.size());
  for (const auto& name : o.cities) {
    if (!fs::is_directory(reader.cityDir(name)))
      throw Error("split", "city " + name + ": folder " + reader.cityDir(name).string() + " not found");
    CityData c;
    c.name = name;
    c.mpp = o.labels == Labels::kCorrected ? data::findVigorCity(name)->metres_per_pixel
                                           : data::kVigorOriginalMetresPerPixel;
    const auto sats = reader.loadSatelliteList(name);
    c.same_train = reader.load(name, "same_area_balanced_train", c.mpp, sats);
    c.same_test = reader.load(name, "same_area_balanced_test", c.mpp, sats);
    if (cross_area) c.pano_label = reader.load(name, "pano_label_balanced", c.mpp, sats);
    cities.push_back(std::move(c));
  }
  std::vector<const CityData*> all;
  for (const auto& c : cities) all.push_back(&c);
  const auto pick = [&](std::initializer_list<const char*> names) {
    std::vector<const CityData*> out;
    for (const auto& c : cities)  // keep the user's city order
      for (const char* n : names)
        if (c.name == n) out.push_back(&c);
    return out;
  };

  json counts = json::object();
  const fs::path tmp = out_dir.tempPath();
  const auto emit = [&](const std::string& setting, const std::vector<std::pair<std::string, const Part*>>& parts) {
    checkLeakage(setting, parts);
    for (const auto& [name, part] : parts) {
      writePart(tmp, setting + "/" + name + ".txt", *part, o.samples, report);
      counts[setting][name] = countPart(*part);
      counts[setting][name]["total"] = part->size();
    }
  };

  {
    const Part train_all = allOf(all, &CityData::same_train);
    const auto [train, val] = splitTrainVal(train_all, o);
    const Part test = allOf(all, &CityData::same_test);
    emit("same_area", {{"train", &train}, {"val", &val}, {"test", &test}});
  }
  if (cross_area) {
    const Part train_all = allOf(pick({"NewYork", "Seattle"}), &CityData::pano_label);
    const auto [train, val] = splitTrainVal(train_all, o);
    const Part test = allOf(pick({"SanFrancisco", "Chicago"}), &CityData::pano_label);
    emit("cross_area", {{"train", &train}, {"val", &val}, {"test", &test}});
  }
  if (tuning) {
    const Part ny = allOf(pick({"NewYork"}), &CityData::same_train);
    const auto [train, val] = splitTrainVal(ny, o);
    emit("tuning", {{"train", &train}, {"val", &val}});
  }

  report.phase("lists_written");
  report.options() = {{"cities", o.cities},
                      {"labels", enumName(kLabelsNames, o.labels)},
                      {"compat", enumName(kValAlgorithmNames, o.algorithm)},
                      {"seed", o.seed},
                      {"val_fraction", o.val_fraction},
                      {"samples", enumName(kSampleKindsNames, o.samples)},
                      {"check_images", o.check_images},
                      {"lenient", o.lenient},
                      {"positive_slack_px", o.positive_slack_px},
                      {"name_tolerance_px", o.name_tolerance_px}};
  report["kind"] = "vigor";
  report["root"] = absolute_root.string();  // inputs' paths are relative to it
  report["algorithm"] = o.algorithm == ValAlgorithm::kOwn
                            ? "validation = first ceil(f*n) of 0..n-1 shuffled by cvml Pcg32(seed, stream 0x5eed5) "
                              "Fisher-Yates; input order kept"
                            : "sklearn train_test_split(lines, test_size=f, random_state=seed): NumPy legacy "
                              "MT19937 permutation; sklearn order";
  json written = json::array();
  for (const auto& [k, v] : counts.items()) written.push_back(k);
  report["settings_written"] = written;
  report["counts"] = counts;
  report["geometry"] = geometry;
  report["warnings"] = warnings;
  // verifySplit reads it back: a name that is not UTF-8 could not be matched, so it is an error.
  report.write(tmp / "manifest.json", false, "split", ReportUtf8::kStrict);
  out_dir.commit();
  json manifest = report.toJson();
  return {manifest, warnings.size()};
}

namespace {
VerifyReport verifyParsed(const fs::path& manifest_path, const json& m, const fs::path& root_override);
}  // namespace

VerifyReport verifySplit(const fs::path& manifest_path, const fs::path& root_override) {
  json m;
  try {
    m = json::parse(readFile(manifest_path, "split"));
  } catch (const json::exception& e) {
    throw Error("split", manifest_path.string() + ": not a valid manifest: " + e.what());
  }
  // A manifest with a missing key or a value of the wrong type (edited by hand, or truncated into
  // valid JSON) is an error naming the file, not nlohmann's bare "key 'samples' not found".
  try {
    return verifyParsed(manifest_path, m, root_override);
  } catch (const json::exception& e) {
    throw Error("split", manifest_path.string() + ": not a cvml-split VIGOR manifest: " + e.what());
  }
}

namespace {
VerifyReport verifyParsed(const fs::path& manifest_path, const json& m, const fs::path& root_override) {
  VerifyReport report;
  if (!m.is_object())
    throw Error("split", manifest_path.string() + ": not a cvml-split VIGOR manifest (not a JSON object)");
  if (m.value("tool", "") != "cvml-split" || m.value("kind", "") != "vigor")
    throw Error("split", manifest_path.string() + ": not a cvml-split VIGOR manifest");
  const fs::path out_dir = manifest_path.parent_path().empty() ? fs::path(".") : manifest_path.parent_path();
  const fs::path root = root_override.empty() ? fs::path(m.at("root").get<std::string>()) : root_override;

  for (const auto& in : m.at("inputs")) {
    const fs::path p = root / in.at("path").get<std::string>();
    if (!fs::is_regular_file(p)) {
      report.differences.push_back("input " + p.string() + ": missing");
      continue;
    }
    if (sha256HexOfFile(p, "split") != in.at("sha256").get<std::string>())
      report.differences.push_back("input " + p.string() + ": sha256 differs from the manifest");
  }
  for (const auto& out : m.at("outputs")) {
    const fs::path p = out_dir / out.at("path").get<std::string>();
    if (!fs::is_regular_file(p)) {
      report.differences.push_back("output " + p.string() + ": missing");
      continue;
    }
    if (sha256HexOfFile(p, "split") != out.at("sha256").get<std::string>())
      report.differences.push_back("output " + p.string() + ": sha256 differs from the manifest");
  }

  // Regenerate from the recorded options and compare ("settings" in manifests written before the
  // common report layout, version 0.1.0).
  const json& s = m.contains("options") ? m.at("options") : m.at("settings");
  VigorSplitOptions o;
  o.root = root;
  o.cities = s.at("cities").get<std::vector<std::string>>();
  // An unknown name is an error naming the manifest, never a silent default.
  const std::string where_settings = manifest_path.string() + (m.contains("options") ? ": options" : ": settings");
  o.labels = parseEnum(kLabelsNames, s.at("labels").get<std::string>(), "split", where_settings + ".labels");
  o.algorithm = parseEnum(kValAlgorithmNames, s.at("compat").get<std::string>(), "split", where_settings + ".compat");
  o.samples = parseEnum(kSampleKindsNames, s.at("samples").get<std::string>(), "split", where_settings + ".samples");
  o.seed = s.at("seed").get<std::uint64_t>();
  o.val_fraction = s.at("val_fraction").get<double>();
  o.check_images = s.at("check_images").get<bool>();
  o.lenient = true;  // report differences rather than stopping at the first violation
  o.positive_slack_px = s.at("positive_slack_px").get<double>();
  o.name_tolerance_px = s.at("name_tolerance_px").get<double>();
  const fs::path regen = fs::temp_directory_path() / ("cvml-split-verify-" + std::to_string(::getpid()));
  o.output = regen;
  o.overwrite = true;
  // The regenerated copy goes whatever happens below (an exception included).
  struct RemoveOnExit {
    fs::path path;
    ~RemoveOnExit() {
      std::error_code ec;
      fs::remove_all(path, ec);
    }
  } cleanup{regen};
  try {
    runVigorSplit(o);
    for (const auto& out : m.at("outputs")) {
      const std::string rel = out.at("path").get<std::string>();
      const fs::path fresh = regen / rel;
      const fs::path existing = out_dir / rel;
      if (!fs::is_regular_file(fresh)) {
        report.differences.push_back("output " + rel + ": not produced when regenerating");
      } else if (fs::is_regular_file(existing) && readFile(fresh, "split") != readFile(existing, "split")) {
        report.differences.push_back("output " + rel + ": regenerating gives different bytes");
      }
    }
  } catch (const Error& e) {
    report.differences.push_back(std::string("regenerating failed: ") + e.what());
  }
  return report;
}
}  // namespace

}  // namespace cvml::splits
