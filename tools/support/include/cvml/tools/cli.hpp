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

#include "cvml/common/enum_names.hpp"

namespace cvml::tools {

struct CommonOptions {
  bool verbose = false;           // --verbose: debug logging
  bool quiet = false;             // --quiet: warnings and errors only, no progress
  std::string progress = "auto";  // --progress auto|bar|lines|off
  unsigned threads = 0;           // --threads: worker threads, 0 = all cores
  bool overwrite = false;         // --overwrite: replace existing outputs
  std::uint64_t seed = 42;        // --seed: the one seed of all randomness

  // --threads resolved (>= 1).
  unsigned threadCount() const;
};

enum CommonFlags : unsigned { kWithThreads = 1, kWithOverwrite = 2, kWithSeed = 4 };

// Adds --verbose, --quiet, --progress and the flagged ones to `app`.
void addCommonOptions(CLI::App& app, CommonOptions& options, unsigned flags);

// An enum option bound through its name table (cvml/common/enum_names.hpp): `--edge skip` stores
// EdgePolicy::kSkip; any other word is a usage error naming the choices; --help shows the names
// and the variable's current value as the default.
template <class E, std::size_t N>
CLI::Option* addEnumOption(CLI::App& app, const std::string& name, E& variable, const EnumNames<E, N>& table,
                           const std::string& description) {
  std::string names;
  for (const auto& entry : table) names += (names.empty() ? "" : ",") + std::string(entry.first);
  CLI::Option* opt = app.add_option_function<std::string>(
      name, [&variable, table](const std::string& text) { variable = parseEnum(table, text, "cli", "value"); },
      description);
  opt->check(CLI::Validator(
      [table](const std::string& text) -> std::string {
        for (const auto& entry : table)
          if (text == entry.first) return {};
        return "'" + text + "' is not " + enumChoices(table);
      },
      "{" + names + "}"));
  opt->default_str(enumName(table, variable));
  return opt;
}

// Parses, applies logging/progress settings, runs `body`, maps the outcome to an exit code.
int runTool(CLI::App& app, int argc, char** argv, const CommonOptions& options, const std::function<void()>& body);

}  // namespace cvml::tools
