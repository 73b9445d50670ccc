#pragma once
// The one reader of cvml's header-keyed CSV tables (pose CSVs, stitch --index and --gcp, the
// synthetic traversals, the loader's samples.csv, metrics and per-sample CSVs).
//
// Format: RFC 4180 fields -- a field may be quoted ("..."), a quote inside one is doubled (""),
// and a quoted field may hold commas (VIGOR's panorama names do) -- one record per line (no line
// breaks inside fields: none of cvml's tables has them). '\n' or "\r\n" line ends. The first
// non-blank line is the header; its names are trimmed of spaces and must be distinct. Blank lines
// are skipped. Every record must have the header's field count. Field text is trimmed of spaces
// and tabs around it (quotes keep what is inside them).
// Errors are cvml::Error(component, "<file>:<line>: ..."): an empty file, a duplicate or empty
// column name, an unterminated quote, text after a closing quote, a field count that differs from
// the header's, a missing required column, a field that is not a finite number.

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <initializer_list>
#include <map>
#include <string>
#include <string_view>
#include <vector>

namespace cvml {

// Splits one CSV record strictly (the rules above); `at` ("file:line") prefixes errors.
std::vector<std::string> parseCsvRecord(std::string_view line, std::string_view component, const std::string& at);

class CsvTable {
 public:
  // comments: lines whose first non-blank character is '#' are skipped (the --gcp format).
  static CsvTable read(const std::filesystem::path& path, std::string_view component, bool comments = false);

  const std::filesystem::path& path() const { return path_; }
  const std::vector<std::string>& columns() const { return header_; }
  bool has(std::string_view column) const;
  // Throws "<file>:<header line>: the header needs column(s) a, b (it has: ...)" for missing ones.
  void require(std::initializer_list<std::string_view> columns) const;

  std::size_t rows() const { return records_.size(); }
  std::size_t line(std::size_t row) const { return lines_.at(row); }  // 1-based line in the file
  std::string where(std::size_t row) const;                           // "file:line"
  // The field of `column` in `row` (the column must exist: require() it first, or check has()).
  const std::string& text(std::size_t row, std::string_view column) const;
  // The field as a finite double / integer; errors name file:line and the column.
  double number(std::size_t row, std::string_view column) const;
  std::int64_t integer(std::size_t row, std::string_view column) const;

 private:
  std::size_t index(std::string_view column) const;
  std::filesystem::path path_;
  std::string component_;
  std::size_t header_line_ = 0;
  std::vector<std::string> header_;
  std::map<std::string, std::size_t, std::less<>> column_;
  std::vector<std::vector<std::string>> records_;
  std::vector<std::size_t> lines_;
};

}  // namespace cvml
