#include "cvml/splits/robotcar_split.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <unordered_map>

#include "cvml/common/atomic_dir.hpp"
#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/report.hpp"
#include "cvml/common/text.hpp"
#include "cvml/data/npy.hpp"
#include "cvml/data/robotcar.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace cvml::splits {

namespace {

json spacingStats(std::vector<double> d, double min_spacing) {
  if (d.empty()) return json::object();
  std::sort(d.begin(), d.end());
  const auto q = [&](double f) {
    return d[std::min(d.size() - 1, static_cast<std::size_t>(f * (d.size() - 1) + 0.5))];
  };
  const auto r3 = [](double v) { return std::round(v * 1000) / 1000; };
  const std::size_t below = static_cast<std::size_t>(std::lower_bound(d.begin(), d.end(), min_spacing) - d.begin());
  return {{"pairs", d.size()},    {"min_m", r3(d.front())}, {"p05_m", r3(q(0.05))},      {"median_m", r3(q(0.5))},
          {"p95_m", r3(q(0.95))}, {"max_m", r3(d.back())},  {"below_min_spacing", below}};
}

const char* roleName(RobotCarRole r) {
  return r == RobotCarRole::kTraining ? "training" : r == RobotCarRole::kValidation ? "validation" : "test";
}

}  // namespace

std::pair<std::string, RobotCarRole> parseRobotCarRole(const std::string& text) {
  const auto eq = text.find('=');
  if (eq == std::string::npos || eq == 0)
    throw Error("split", "role '" + text + "': expected DATE=training|validation|test");
  const std::string date = text.substr(0, eq), role = text.substr(eq + 1);
  if (role == "training" || role == "train") return {date, RobotCarRole::kTraining};
  if (role == "validation" || role == "val") return {date, RobotCarRole::kValidation};
  if (role == "test") return {date, RobotCarRole::kTest};
  throw Error("split", "role '" + text + "': role must be training, validation or test");
}

void RobotCarSplitOptions::check() const {
  if (!fs::is_directory(traversals)) throw Error("split", "traversals folder " + traversals.string() + " not found");
  if (roles.empty()) throw Error("split", "no --role DATE=ROLE given");
  if (!(min_spacing_m > 0)) throw Error("split", "--min-spacing must be positive");
  std::set<std::string> dates;
  for (const auto& [d, r] : roles) {
    if (!isSafeRelativePath(d) || d.find('/') != std::string::npos)
      throw Error("split", "traversal name '" + d + "' must be a plain name");
    if (!dates.insert(d).second)
      throw Error("split", "traversal " + d + " is given two roles: traversals must be disjoint between roles");
  }
}

json runRobotCarSplit(const RobotCarSplitOptions& o) {
  o.check();
  AtomicDirectory out_dir(o.output, o.overwrite, "split", "manifest.json");
  const fs::path tmp = out_dir.tempPath();
  struct ListOut {
    std::string list, lookup;
    std::vector<double> yaw;
    std::size_t n = 0;
  };
  std::map<std::string, ListOut> lists;  // file stem -> content
  std::vector<std::string> order;        // output list stems in order
  RunReport report("cvml-split");
  json counts = json::object();
  int test_index = 0;
  std::set<std::string> grounds;
  for (const auto& [date, role] : o.roles) {
    const fs::path path = o.traversals / (date + ".csv");
    if (!fs::is_regular_file(path)) throw Error("split", "traversal " + date + ": " + path.string() + " not found");
    const auto track = data::readTraversalCsv(path);
    report.addInput(path.filename().string(), path, {{"rows", track.size()}});
    const std::string stem = role == RobotCarRole::kTraining     ? "training"
                             : role == RobotCarRole::kValidation ? "validation"
                                                                 : "test" + std::to_string(++test_index) + "_j";
    if (!lists.count(stem)) order.push_back(stem);
    ListOut& l = lists[stem];
    std::vector<double> spacing;
    const data::TraversalPose* last = nullptr;
    for (const data::TraversalPose& p : track) {
      const auto gap = [&] { return std::hypot(p.easting_m - last->easting_m, p.northing_m - last->northing_m); };
      if (last && gap() < o.min_spacing_m) continue;
      if (last) spacing.push_back(gap());
      last = &p;
      const data::RobotCarEntry entry = data::robotCarEntry(date, p.easting_m, p.northing_m);
      if (!grounds.insert(entry.ground).second)
        throw Error("split", where(path, p.line) + ": ground image " + entry.ground + " is selected twice");
      l.list += data::formatRobotCarListLine(entry);
      l.lookup += data::formatRobotCarLookupLine(data::robotCarLookup(entry, p.timestamp_us));
      l.yaw.push_back(p.yaw_rad);
      ++l.n;
    }
    counts[stem][date] = {{"role", roleName(role)},
                          {"poses", track.size()},
                          {"selected", spacing.size() + (last ? 1 : 0)},
                          {"spacing", spacingStats(spacing, o.min_spacing_m)}};
  }
  const auto emit = [&](const std::string& rel, const std::string& content) {
    writeFileAtomic(tmp / rel, content, false, "split");
    report.addOutputBytes(rel, content);
  };
  std::string lookup_test;
  std::vector<double> yaw_test;
  for (const std::string& stem : order) {
    const ListOut& l = lists[stem];
    emit(stem + ".txt", l.list);
    if (stem == "training" || stem == "validation") {
      emit("lookup_" + stem + ".txt", l.lookup);
      const auto bytes = data::encodeNpy1D(l.yaw);
      emit(stem == "training" ? "train_yaw.npy" : "val_yaw.npy", std::string(bytes.begin(), bytes.end()));
    } else {
      lookup_test += l.lookup;
      yaw_test.insert(yaw_test.end(), l.yaw.begin(), l.yaw.end());
    }
  }
  if (test_index > 0) {
    emit("lookup_test.txt", lookup_test);
    const auto bytes = data::encodeNpy1D(yaw_test);
    emit("test_yaw.npy", std::string(bytes.begin(), bytes.end()));
  }
  json roles = json::array();
  for (const auto& [d, r] : o.roles) roles.push_back({d, roleName(r)});
  report.options() = {{"roles", roles}, {"min_spacing_m", o.min_spacing_m}};
  report["kind"] = "robotcar";
  report["traversals"] = fs::absolute(o.traversals).lexically_normal().string();  // inputs' paths are under it
  report["algorithm"] =
      "per traversal in time order: keep the first pose, then each pose >= min_spacing_m from the last kept";
  report["counts"] = counts;
  report.phase("lists_written");
  report.write(tmp / "manifest.json", false, "split", ReportUtf8::kStrict);
  out_dir.commit();
  return report.toJson();
}

json robotCarListStats(const fs::path& dir, double min_spacing_m) {
  json out = json::object();
  std::unordered_map<std::string, std::string> traversal_list;  // traversal -> list
  std::unordered_map<std::string, std::int64_t> t_of;
  for (const char* lk : {"lookup_training.txt", "lookup_validation.txt", "lookup_test.txt"})
    if (fs::is_regular_file(dir / lk))
      for (const auto& l : data::readRobotCarLookup(dir / lk)) t_of[l.ground] = l.timestamp_us;
  std::vector<std::pair<std::string, std::string>> files = {{"training.txt", "train_yaw.npy"},
                                                            {"validation.txt", "val_yaw.npy"}};
  for (int k = 1; fs::is_regular_file(dir / ("test" + std::to_string(k) + "_j.txt")); ++k)
    files.push_back({"test" + std::to_string(k) + "_j.txt", ""});
  std::size_t test_total = 0;
  for (const auto& [list, yaw] : files) {
    if (!fs::is_regular_file(dir / list)) continue;
    const auto entries = data::readRobotCarList(dir / list);
    json info = {{"lines", entries.size()}};
    if (!yaw.empty() && fs::is_regular_file(dir / yaw)) {
      const auto y = data::readNpy1D(dir / yaw);
      info["yaw_values"] = y.size();
      if (y.size() != entries.size())
        throw Error("split", (dir / yaw).string() + ": " + std::to_string(y.size()) + " yaw values for " +
                                 std::to_string(entries.size()) + " lines of " + list);
    }
    if (list.rfind("test", 0) == 0) test_total += entries.size();
    std::map<std::string, std::vector<const data::RobotCarEntry*>> by_trav;
    for (const auto& e : entries) by_trav[e.traversal].push_back(&e);
    std::vector<double> spacing;
    json travs = json::object();
    bool timed = true;
    for (auto& [trav, es] : by_trav) {
      const auto [it, fresh] = traversal_list.emplace(trav, list);
      if (!fresh && it->second != list)
        throw Error("split", "traversal " + trav + " is in both " + it->second + " and " + list);
      travs[trav] = es.size();
      if (std::all_of(es.begin(), es.end(), [&](auto* e) { return t_of.count(e->ground) > 0; })) {
        std::sort(es.begin(), es.end(), [&](auto* a, auto* b) { return t_of.at(a->ground) < t_of.at(b->ground); });
        for (std::size_t i = 1; i < es.size(); ++i)
          spacing.push_back(
              std::hypot(es[i]->easting_m - es[i - 1]->easting_m, es[i]->northing_m - es[i - 1]->northing_m));
      } else {
        timed = false;
        for (std::size_t i = 0; i < es.size(); ++i) {  // nearest neighbour within the traversal
          double best = 1e300;
          for (std::size_t j = 0; j < es.size(); ++j)
            if (j != i)
              best = std::min(best,
                              std::hypot(es[i]->easting_m - es[j]->easting_m, es[i]->northing_m - es[j]->northing_m));
          if (es.size() > 1) spacing.push_back(best);
        }
      }
    }
    info["traversals"] = travs;
    info["spacing_order"] = timed ? "time (lookup timestamps)" : "nearest neighbour";
    info["spacing"] = spacingStats(spacing, min_spacing_m);
    out[list] = info;
  }
  if (fs::is_regular_file(dir / "test_yaw.npy")) {
    const auto y = data::readNpy1D(dir / "test_yaw.npy");
    if (y.size() != test_total)
      throw Error("split", (dir / "test_yaw.npy").string() + ": " + std::to_string(y.size()) + " yaw values for " +
                               std::to_string(test_total) + " test lines");
    out["test_yaw.npy"] = {{"values", y.size()}};
  }
  return out;
}

}  // namespace cvml::splits
