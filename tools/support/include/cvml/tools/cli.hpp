#pragma once
// What every cvml-* main shares: the common options (CLI vocabulary of ARCHITECTURE.md) and the
// mapping of outcomes to exit codes:
//   0  success (and --help)
//   1  a cvml::Error or any other failure: ONE line "<tool>: <message>" on stderr
//   2  a usage error (bad or missing options): CLI11's message and a pointer to --help

#include <CLI/CLI.hpp>

#include <cstdint>
#include <functional>
#include <string>

namespace cvml::tools {

struct CommonOptions {
  bool verbose = false;         // --verbose: debug logging
  bool quiet = false;           // --quiet: warnings and errors only, no progress
  std::string progress = "auto";  // --progress auto|bar|lines|off
  unsigned threads = 0;         // --threads: worker threads, 0 = all cores
  bool overwrite = false;       // --overwrite: replace existing outputs
  std::uint64_t seed = 42;      // --seed: the one seed of all randomness

  // --threads resolved (>= 1).
  unsigned threadCount() const;
};

enum CommonFlags : unsigned { kWithThreads = 1, kWithOverwrite = 2, kWithSeed = 4 };

// Adds --verbose, --quiet, --progress and the flagged ones to `app`.
void addCommonOptions(CLI::App& app, CommonOptions& options, unsigned flags);

// Parses, applies logging/progress settings, runs `body`, maps the outcome to an exit code.
int runTool(CLI::App& app, int argc, char** argv, const CommonOptions& options,
            const std::function<void()>& body);

}  // namespace cvml::tools
