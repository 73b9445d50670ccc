#pragma once
#include <filesystem>
#include <string>
#include <vector>

#include "cvml/common/text.hpp"

// Reads a tests/data/splits/sklearn_split_<n>.txt fixture: test indices, "--", train indices.
inline std::pair<std::vector<std::size_t>, std::vector<std::size_t>> readSklearnFixture(
    const std::filesystem::path& path) {
  std::vector<std::size_t> test, train;
  bool second = false;
  for (const auto& l : cvml::readLines(path, "test")) {
    if (l == "--") {
      second = true;
      continue;
    }
    (second ? train : test).push_back(static_cast<std::size_t>(cvml::parseInt(l, "test", "idx")));
  }
  return {test, train};
}
