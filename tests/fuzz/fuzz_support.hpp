#pragma once
// Shared by the libFuzzer targets (tests/fuzz, -DCVML_FUZZ=ON, run by bench/fuzz.sh).
//
// Each target turns its input into the file(s) a cvml parser reads, in a scratch folder of its own
// process, and calls the parser as the tools do. The contract under test: any input either parses
// or throws cvml::Error (the one-line message a tool prints). Anything else -- another exception
// type, a crash, a sanitizer report, a hang or runaway memory (libFuzzer's -timeout / -rss_limit_mb)
// -- is a finding; fixed findings become regression inputs in corpus/<target>/ and tests.

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fstream>
#include <string>
#include <typeinfo>

#include "cvml/common/error.hpp"

namespace cvml::fuzz {

// The process's scratch folder, removed when the process exits normally (libFuzzer's -runs and
// -max_total_time end with exit(); a crash leaves it for the reproducer's sake).
inline const std::filesystem::path& scratch() {
  struct Scratch {
    std::filesystem::path dir = std::filesystem::temp_directory_path() / ("cvml-fuzz-" + std::to_string(::getpid()));
    Scratch() { std::filesystem::create_directories(dir); }
    ~Scratch() {
      std::error_code ec;
      std::filesystem::remove_all(dir, ec);
    }
  };
  static const Scratch s;
  return s.dir;
}

inline std::filesystem::path put(const std::string& name, const std::string& bytes) {
  const auto p = scratch() / name;
  std::filesystem::create_directories(p.parent_path());
  std::ofstream(p, std::ios::binary | std::ios::trunc).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  return p;
}

// Runs fn; cvml::Error is the expected way to refuse an input, anything else aborts (a finding).
template <class Fn>
void expectParsedOrError(Fn&& fn) {
  try {
    fn();
  } catch (const cvml::Error&) {
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cvml-fuzz: an input ended in %s (not cvml::Error): %s\n", typeid(e).name(), e.what());
    std::abort();
  }
}

}  // namespace cvml::fuzz
