#pragma once
// Small, strict text helpers shared by every reader: splitting, number parsing that rejects
// trailing junk, whole-file reading, and number formatting that round-trips.
//
// Parsing errors say what was expected; callers prefix file and line ("file.txt:12: ...").

#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

namespace cvml {

std::string_view trim(std::string_view s);
// Splits on runs of spaces/tabs; no empty fields.
std::vector<std::string_view> splitWhitespace(std::string_view s);
// Splits on every `sep` (empty fields kept).
std::vector<std::string_view> split(std::string_view s, char sep);
bool startsWith(std::string_view s, std::string_view prefix);
bool endsWith(std::string_view s, std::string_view suffix);

// Strict parsers: the whole field must be a finite number (double) or an integer in range.
// On failure they throw cvml::Error(component, "<what>: expected a number, got '<s>'").
double parseDouble(std::string_view s, std::string_view component, std::string_view what);
std::int64_t parseInt(std::string_view s, std::string_view component, std::string_view what);
// Non-throwing forms.
bool tryParseDouble(std::string_view s, double& out);
bool tryParseInt(std::string_view s, std::int64_t& out);

// Shortest decimal text that reads back to exactly the same double ("0.1", "619787.1450088092",
// "600000"); plain notation for 1e-4 <= |v| < 1e16, scientific outside.
std::string formatDouble(double v);

// Whole file as bytes; error names the file.
std::string readFile(const std::filesystem::path& path, std::string_view component);
// Lines without their '\n' (and a trailing '\r' removed); a final newline adds no empty line.
std::vector<std::string> readLines(const std::filesystem::path& path, std::string_view component);

// A CSV field (RFC 4180): quoted, with doubled quotes, when it holds a comma, quote or newline
// (VIGOR's panorama names hold commas); unchanged otherwise.
std::string csvField(std::string_view s);
// (Read back by parseCsvRecord / CsvTable, cvml/common/csv.hpp.)

// Joins "path:line" for messages.
std::string where(const std::filesystem::path& path, std::size_t line_number);

}  // namespace cvml

namespace cvml {
// True for a relative path that stays inside its root: not empty, not absolute, no "." or ".."
// component, no backslash, no NUL. Dataset lists must only hold such paths.
bool isSafeRelativePath(std::string_view path);
}  // namespace cvml
