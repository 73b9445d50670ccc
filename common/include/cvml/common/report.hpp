#pragma once
// The JSON report (or manifest) a tool writes beside its outputs: one layout for cvml-stitch,
// cvml-sample, cvml-split and cvml-synth. The common top-level keys:
//   "tool"     the executable, e.g. "cvml-stitch"
//   "version"  kVersion of the build that wrote it
//   "inputs"   [{"path", "sha256", "bytes", ...}]: every file the outputs were made from ("path" as
//              the tool names it: relative to an input root the report records, or as given)
//   "options"  {...}: every setting that shapes the outputs (not --threads, --quiet, ...)
//   "outputs"  [{"path", "sha256", "bytes", ...}]: the files written, "path" relative to the
//              report's own folder (sha256 = the file's bytes, as `sha256sum` prints it)
//   "timings"  {"<phase>": s, ..., "total": s}: wall seconds from the start of the run to the end
//              of each phase (JSON objects are unordered: ascending values give the order)
// Tool-specific results (counts, grid, warnings, ...) sit beside them under their own keys.
// Everything but "timings" is a function of the inputs and the options: two runs of the same job
// give reports equal after withoutTimings().

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>
#include <vector>

namespace cvml {

class Progress;

// Names from file systems and user CSVs need not be UTF-8, JSON must be.
enum class ReportUtf8 {
  kReplace,  // invalid bytes become U+FFFD (informational reports)
  kStrict,   // an invalid name is a cvml::Error naming the report (reports read back by a tool)
};

class RunReport {
 public:
  // Starts the clock of "timings".
  explicit RunReport(std::string tool);

  // A file read: its sha256 and size are taken from `file` (error names it); `extra` keys are
  // merged into the entry.
  void addInput(std::string path, const std::filesystem::path& file, nlohmann::json extra = nlohmann::json::object());
  // Many files read / written, hashed on `threads` threads (parallelFor rules; `progress` counts
  // the files when given), listed in the given order.
  struct File {
    std::string path;
    std::filesystem::path file;
    nlohmann::json extra = nlohmann::json::object();
  };
  void addInputs(const std::vector<File>& files, int threads, Progress* progress = nullptr);
  // A file read whose hash the caller already has (one big input shared by several reports).
  void addInputHashed(std::string path, std::string sha256, std::uintmax_t bytes,
                      nlohmann::json extra = nlohmann::json::object());
  // A file written: from the file on disk, or from the bytes just written (no second read).
  void addOutput(std::string path, const std::filesystem::path& file, nlohmann::json extra = nlohmann::json::object());
  void addOutputBytes(std::string path, std::string_view bytes, nlohmann::json extra = nlohmann::json::object());
  void addOutputs(const std::vector<File>& files, int threads, Progress* progress = nullptr);

  nlohmann::json& options() { return options_; }
  // A tool-specific key; the common keys are refused (std::logic_error: a programming error).
  nlohmann::json& operator[](const std::string& key);

  // Ends phase `name`: timings[name] = seconds since the start.
  void phase(const std::string& name);
  double seconds() const;

  // The report as JSON, with timings.total = seconds() now.
  nlohmann::json toJson() const;
  // toJson() as text, 2-space indented with a final newline.
  std::string text(ReportUtf8 utf8, std::string_view component) const;
  // text() written atomically to `path` (cvml/common/atomic_output.hpp rules).
  void write(const std::filesystem::path& path, bool overwrite, std::string_view component, ReportUtf8 utf8) const;

 private:
  std::string tool_;
  nlohmann::json inputs_ = nlohmann::json::array(), options_ = nlohmann::json::object(),
                 outputs_ = nlohmann::json::array(), timings_ = nlohmann::json::object(),
                 extra_ = nlohmann::json::object();
  std::chrono::steady_clock::time_point start_;
};

// `report` less its "timings": the reproducible part, for comparing two runs.
nlohmann::json withoutTimings(nlohmann::json report);

}  // namespace cvml
