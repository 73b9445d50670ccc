#include "cvml/tools/cli.hpp"

#include <cstdio>
#include <exception>
#include <thread>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/progress.hpp"
#include "cvml/common/temporaries.hpp"
#include "cvml/common/version.hpp"

namespace cvml::tools {

unsigned CommonOptions::threadCount() const {
  if (threads > 0) return threads;
  const unsigned hw = std::thread::hardware_concurrency();
  return hw > 0 ? hw : 1;
}

void addCommonOptions(CLI::App& app, CommonOptions& o, unsigned flags) {
  app.set_version_flag("--version", kVersion, "Print the version and exit");
  app.add_flag("-v,--verbose", o.verbose, "Print debug messages");
  app.add_flag("-q,--quiet", o.quiet, "Print only warnings and errors, no progress");
  app.add_option("--progress", o.progress,
                 "Progress display: auto (bar on a terminal, lines otherwise), bar, lines, off")
      ->check(CLI::IsMember({"auto", "bar", "lines", "off"}))
      ->capture_default_str();
  if (flags & kWithThreads)
    app.add_option("--threads", o.threads, "Worker threads (0 = all cores; at most 1024)")
        ->check(CLI::Range(0u, 1024u))
        ->capture_default_str();
  if (flags & kWithOverwrite) app.add_flag("--overwrite", o.overwrite, "Replace existing outputs");
  if (flags & kWithSeed)
    app.add_option("--seed", o.seed, "Seed of all randomness (same seed, same bytes)")->capture_default_str();
}

int runTool(CLI::App& app, int argc, char** argv, const CommonOptions& o, const std::function<void()>& body) {
  const std::string name = app.get_name();
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp&) {
    std::printf("%s", app.help().c_str());
    return 0;
  } catch (const CLI::CallForAllHelp&) {
    std::printf("%s", app.help("", CLI::AppFormatMode::All).c_str());
    return 0;
  } catch (const CLI::CallForVersion& e) {
    std::printf("%s %s\n", name.c_str(), e.what());
    return 0;
  } catch (const CLI::Success&) {
    return 0;
  } catch (const CLI::ParseError& e) {
    std::fprintf(stderr, "%s: %s\nRun '%s --help' for usage.\n", name.c_str(), e.what(), name.c_str());
    return 2;
  }
  setLogLevel(o.verbose ? LogLevel::kDebug : o.quiet ? LogLevel::kWarning : LogLevel::kInfo);
  ProgressMode mode = ProgressMode::kAuto;
  if (o.quiet || o.progress == "off")
    mode = ProgressMode::kOff;
  else if (o.progress == "bar")
    mode = ProgressMode::kBar;
  else if (o.progress == "lines")
    mode = ProgressMode::kLines;
  setDefaultProgressMode(mode);
  // Ctrl-C / kill: the temporaries of unfinished outputs go with the process.
  temporaries::installSignalCleanup();
  try {
    body();
    return 0;
  } catch (const Error& e) {
    std::fprintf(stderr, "%s: %s\n", name.c_str(), e.what());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: unexpected error: %s\n", name.c_str(), e.what());
  }
  return 1;
}

}  // namespace cvml::tools
