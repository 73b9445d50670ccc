#pragma once
// One name table per option enum: the spelling on the command line, in configs and in reports is
// defined once, beside the enum, and parsed and printed through the same table.
//
//   inline constexpr EnumNames<EdgePolicy, 3> kEdgePolicyNames{{{"error", EdgePolicy::kError}, ...}};
//   parseEnum(kEdgePolicyNames, "skip", "sample", "edge policy")  -> EdgePolicy::kSkip
//   enumName(kEdgePolicyNames, EdgePolicy::kSkip)                 -> "skip"
// The tools bind the same table to CLI11 (cvml/tools/cli.hpp: addEnumOption).
#include <array>
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <utility>

#include "cvml/common/error.hpp"

namespace cvml {

template <class E, std::size_t N>
using EnumNames = std::array<std::pair<const char*, E>, N>;

// "a, b or c": the table's names for messages.
template <class E, std::size_t N>
std::string enumChoices(const EnumNames<E, N>& table) {
  std::string out;
  for (std::size_t i = 0; i < N; ++i) {
    if (i) out += i + 1 == N ? " or " : ", ";
    out += table[i].first;
  }
  return out;
}

// The value named `text` (exact, case-sensitive), or nothing.
template <class E, std::size_t N>
std::optional<E> tryParseEnum(const EnumNames<E, N>& table, std::string_view text) {
  for (const auto& [name, value] : table)
    if (text == name) return value;
  return std::nullopt;
}

// The value named `text`; otherwise cvml::Error(component, "<what> '<text>' is not a, b or c").
template <class E, std::size_t N>
E parseEnum(const EnumNames<E, N>& table, std::string_view text, std::string_view component, std::string_view what) {
  if (const auto value = tryParseEnum(table, text)) return *value;
  throw Error(std::string(component), std::string(what) + " '" + std::string(text) + "' is not " + enumChoices(table));
}

// The name of `value`; a value outside the table (a cast int) is a programming error.
template <class E, std::size_t N>
const char* enumName(const EnumNames<E, N>& table, E value) {
  for (const auto& [name, v] : table)
    if (v == value) return name;
  throw Error("internal", "enum value " + std::to_string(static_cast<long long>(value)) + " has no name");
}

}  // namespace cvml
