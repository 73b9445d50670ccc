#include "cvml/common/csv.hpp"

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml {

namespace {
bool blank(char c) {
  return c == ' ' || c == '\t';
}
}  // namespace

std::vector<std::string> parseCsvRecord(std::string_view line, std::string_view component, const std::string& at) {
  std::vector<std::string> out;
  std::size_t i = 0;
  for (;;) {
    while (i < line.size() && blank(line[i])) ++i;
    std::string field;
    if (i < line.size() && line[i] == '"') {
      const std::size_t open = i++;
      for (;;) {
        if (i >= line.size())
          throw Error(component, at + ": the quoted field at column " + std::to_string(open + 1) + " is not closed");
        if (line[i] == '"') {
          if (i + 1 < line.size() && line[i + 1] == '"') {
            field += '"';
            i += 2;
            continue;
          }
          ++i;
          break;
        }
        field += line[i++];
      }
      while (i < line.size() && blank(line[i])) ++i;
      if (i < line.size() && line[i] != ',')
        throw Error(component, at + ": text after the closing quote at column " + std::to_string(i + 1));
    } else {
      const std::size_t start = i;
      while (i < line.size() && line[i] != ',') {
        if (line[i] == '"')
          throw Error(component, at + ": a quote inside an unquoted field at column " + std::to_string(i + 1) +
                                     " (quote the whole field and double the quote)");
        ++i;
      }
      field = std::string(trim(line.substr(start, i - start)));
    }
    out.push_back(std::move(field));
    if (i >= line.size()) return out;
    ++i;  // the comma
  }
}

CsvTable CsvTable::read(const std::filesystem::path& path, std::string_view component, bool comments) {
  CsvTable t;
  t.path_ = path;
  t.component_ = std::string(component);
  const auto lines = readLines(path, component);
  const auto skip = [&](const std::string& l) {
    const auto s = trim(l);
    return s.empty() || (comments && s.front() == '#');
  };
  std::size_t i = 0;
  while (i < lines.size() && skip(lines[i])) ++i;
  if (i == lines.size()) throw Error(component, path.string() + ": empty file (no header line)");
  t.header_line_ = i + 1;
  t.header_ = parseCsvRecord(lines[i], component, cvml::where(path, i + 1));
  for (std::size_t c = 0; c < t.header_.size(); ++c) {
    if (t.header_[c].empty())
      throw Error(component,
                  cvml::where(path, i + 1) + ": column " + std::to_string(c + 1) + " of the header has no name");
    if (!t.column_.emplace(t.header_[c], c).second)
      throw Error(component, cvml::where(path, i + 1) + ": column '" + t.header_[c] + "' appears twice in the header");
  }
  for (++i; i < lines.size(); ++i) {
    if (skip(lines[i])) continue;
    const std::string at = cvml::where(path, i + 1);
    auto f = parseCsvRecord(lines[i], component, at);
    if (f.size() != t.header_.size())
      throw Error(component,
                  at + ": " + std::to_string(f.size()) + " fields, the header has " + std::to_string(t.header_.size()));
    t.records_.push_back(std::move(f));
    t.lines_.push_back(i + 1);
  }
  return t;
}

bool CsvTable::has(std::string_view column) const {
  return column_.find(column) != column_.end();
}

void CsvTable::require(std::initializer_list<std::string_view> columns) const {
  std::string missing;
  for (std::string_view c : columns)
    if (!has(c)) missing += (missing.empty() ? "" : ", ") + std::string(c);
  if (missing.empty()) return;
  std::string present;
  for (const auto& h : header_) present += (present.empty() ? "" : ", ") + h;
  throw Error(component_, cvml::where(path_, header_line_) + ": the header needs column(s) " + missing +
                              " (it has: " + present + ")");
}

std::string CsvTable::where(std::size_t row) const {
  return cvml::where(path_, line(row));
}

std::size_t CsvTable::index(std::string_view column) const {
  const auto it = column_.find(column);
  if (it == column_.end())
    throw Error(component_,
                path_.string() + ": no column '" + std::string(column) + "' (internal: require() it first)");
  return it->second;
}

const std::string& CsvTable::text(std::size_t row, std::string_view column) const {
  return records_.at(row)[index(column)];
}

double CsvTable::number(std::size_t row, std::string_view column) const {
  return parseDouble(text(row, column), component_, where(row) + ": " + std::string(column));
}

std::int64_t CsvTable::integer(std::size_t row, std::string_view column) const {
  return parseInt(text(row, column), component_, where(row) + ": " + std::string(column));
}

}  // namespace cvml
