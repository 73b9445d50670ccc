#include "cvml/common/report.hpp"

#include <stdexcept>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/hash.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/version.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace cvml {
namespace {

constexpr const char* kCommonKeys[] = {"tool", "version", "inputs", "options", "outputs", "timings"};

json fileEntry(std::string path, std::string sha256, std::uintmax_t bytes, json extra) {
  json e = {{"path", std::move(path)}, {"sha256", std::move(sha256)}, {"bytes", bytes}};
  for (auto& [k, v] : extra.items()) e[k] = std::move(v);
  return e;
}

std::uintmax_t fileBytes(const fs::path& file, std::string_view component) {
  std::error_code ec;
  const auto n = fs::file_size(file, ec);
  if (ec) throw Error(component, file.string() + ": " + ec.message());
  return n;
}

// The entries of `files`, hashed on `threads` threads.
std::vector<json> hashedEntries(const std::vector<RunReport::File>& files, int threads, Progress* progress) {
  std::vector<json> out(files.size());
  parallelFor(
      files.size(), threads,
      [&](std::size_t i) {
        out[i] = fileEntry(files[i].path, sha256HexOfFile(files[i].file, "report"), fileBytes(files[i].file, "report"),
                           files[i].extra);
      },
      progress);
  return out;
}

}  // namespace

RunReport::RunReport(std::string tool) : tool_(std::move(tool)), start_(std::chrono::steady_clock::now()) {}

void RunReport::addInput(std::string path, const fs::path& file, json extra) {
  std::string sha = sha256HexOfFile(file, "report");
  inputs_.push_back(fileEntry(std::move(path), std::move(sha), fileBytes(file, "report"), std::move(extra)));
}

void RunReport::addInputs(const std::vector<File>& files, int threads, Progress* progress) {
  for (auto& e : hashedEntries(files, threads, progress)) inputs_.push_back(std::move(e));
}

void RunReport::addInputHashed(std::string path, std::string sha256, std::uintmax_t bytes, json extra) {
  inputs_.push_back(fileEntry(std::move(path), std::move(sha256), bytes, std::move(extra)));
}

void RunReport::addOutput(std::string path, const fs::path& file, json extra) {
  std::string sha = sha256HexOfFile(file, "report");
  outputs_.push_back(fileEntry(std::move(path), std::move(sha), fileBytes(file, "report"), std::move(extra)));
}

void RunReport::addOutputBytes(std::string path, std::string_view bytes, json extra) {
  outputs_.push_back(fileEntry(std::move(path), sha256Hex(bytes), bytes.size(), std::move(extra)));
}

void RunReport::addOutputs(const std::vector<File>& files, int threads, Progress* progress) {
  for (auto& e : hashedEntries(files, threads, progress)) outputs_.push_back(std::move(e));
}

json& RunReport::operator[](const std::string& key) {
  for (const char* k : kCommonKeys)
    if (key == k) throw std::logic_error("RunReport: '" + key + "' is a common key, set through its member");
  return extra_[key];
}

void RunReport::phase(const std::string& name) {
  timings_[name] = seconds();
}

double RunReport::seconds() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

json RunReport::toJson() const {
  nlohmann::json j = extra_;
  j["tool"] = tool_;
  j["version"] = kVersion;
  j["inputs"] = inputs_;
  j["options"] = options_;
  j["outputs"] = outputs_;
  j["timings"] = timings_;
  j["timings"]["total"] = seconds();
  return j;
}

std::string RunReport::text(ReportUtf8 utf8, std::string_view component) const {
  const nlohmann::json j = toJson();
  if (utf8 == ReportUtf8::kReplace) return j.dump(2, ' ', false, nlohmann::json::error_handler_t::replace) + "\n";
  try {
    return j.dump(2) + "\n";
  } catch (const nlohmann::json::type_error& e) {
    throw Error(component, tool_ + " report: a name or path is not valid UTF-8 (" + std::string(e.what()) + ")");
  }
}

void RunReport::write(const fs::path& path, bool overwrite, std::string_view component, ReportUtf8 utf8) const {
  writeFileAtomic(path, text(utf8, component), overwrite, component);
}

nlohmann::json withoutTimings(nlohmann::json report) {
  if (report.is_object()) report.erase("timings");
  return report;
}

}  // namespace cvml
