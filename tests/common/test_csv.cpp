// cvml::CsvTable / parseCsvRecord: RFC 4180 quoting, the header, strict field counts and numbers,
// file:line in every error.
#include <catch2/catch.hpp>
#include <fstream>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

using namespace cvml;

TEST_CASE("parseCsvRecord: RFC 4180 quoting, trimming, strict quotes") {
  using V = std::vector<std::string>;
  CHECK(parseCsvRecord("a,b,c", "t", "f:1") == V{"a", "b", "c"});
  CHECK(parseCsvRecord(" a , b ,c ", "t", "f:1") == V{"a", "b", "c"});
  CHECK(parseCsvRecord("a,,", "t", "f:1") == V{"a", "", ""});
  CHECK(parseCsvRecord("", "t", "f:1") == V{""});
  // VIGOR panorama names hold commas; a doubled quote is one quote; spaces inside quotes stay.
  CHECK(parseCsvRecord("\"rTW64,40.731011,-73.995289,.jpg\",NewYork", "t", "f:1") ==
        V{"rTW64,40.731011,-73.995289,.jpg", "NewYork"});
  CHECK(parseCsvRecord("\"say \"\"hi\"\"\", \" x \"", "t", "f:1") == V{"say \"hi\"", " x "});
  // What csvField writes, parseCsvRecord reads back.
  for (const std::string s : {"plain", "a,b", "q\"uote", "", " lead"}) {
    const std::string line = csvField(s) + "," + csvField("z");
    CHECK(parseCsvRecord(line, "t", "f:1") == V{std::string(csvField(s) == s ? std::string(trim(s)) : s), "z"});
  }
  CHECK_THROWS_WITH(parseCsvRecord("a,\"open", "t", "f.csv:3"),
                    "t: f.csv:3: the quoted field at column 3 is not closed");
  CHECK_THROWS_WITH(parseCsvRecord("\"a\"b,c", "t", "f.csv:3"), "t: f.csv:3: text after the closing quote at column 4");
  CHECK_THROWS_WITH(parseCsvRecord("a\"b", "t", "f.csv:3"),
                    Catch::StartsWith("t: f.csv:3: a quote inside an unquoted field at column 2"));
}

TEST_CASE("CsvTable: header-keyed columns, field counts and numbers with file:line") {
  std::ofstream("t.csv") << "\n x ,name,heading\r\n1.5,\"a,b\",90\n\n-2,c,-45\n";
  const CsvTable t = CsvTable::read("t.csv", "test");
  CHECK(t.columns() == std::vector<std::string>{"x", "name", "heading"});
  REQUIRE(t.rows() == 2);
  CHECK(t.line(0) == 3);
  CHECK(t.line(1) == 5);
  CHECK(t.where(1) == "t.csv:5");
  CHECK(t.number(0, "x") == 1.5);
  CHECK(t.text(0, "name") == "a,b");
  CHECK(t.integer(1, "heading") == -45);
  CHECK(t.has("name"));
  CHECK_FALSE(t.has("y"));
  t.require({"x", "heading"});
  CHECK_THROWS_WITH(t.require({"x", "y", "z"}),
                    "test: t.csv:2: the header needs column(s) y, z (it has: x, name, heading)");
  CHECK_THROWS_WITH(t.integer(0, "x"), "test: t.csv:3: x: expected an integer, got '1.5'");
  CHECK_THROWS_WITH(t.number(0, "name"), "test: t.csv:3: name: expected a finite number, got 'a,b'");

  std::ofstream("count.csv") << "a,b\n1,2\n1,2,3\n";
  CHECK_THROWS_WITH(CsvTable::read("count.csv", "test"), "test: count.csv:3: 3 fields, the header has 2");
  std::ofstream("dup.csv") << "a,b,a\n";
  CHECK_THROWS_WITH(CsvTable::read("dup.csv", "test"), "test: dup.csv:1: column 'a' appears twice in the header");
  std::ofstream("noname.csv") << "a,,b\n";
  CHECK_THROWS_WITH(CsvTable::read("noname.csv", "test"), "test: noname.csv:1: column 2 of the header has no name");
  std::ofstream("empty.csv") << "\n  \n";
  CHECK_THROWS_WITH(CsvTable::read("empty.csv", "test"), "test: empty.csv: empty file (no header line)");
  std::ofstream("nan.csv") << "v\nnan\n";
  CHECK_THROWS_WITH(CsvTable::read("nan.csv", "test").number(0, "v"),
                    "test: nan.csv:2: v: expected a finite number, got 'nan'");
  // Comments, when asked for (the --gcp format).
  std::ofstream("c.csv") << "# points\ncol,row\n# one\n1,2\n";
  const CsvTable c = CsvTable::read("c.csv", "test", true);
  REQUIRE(c.rows() == 1);
  CHECK(c.line(0) == 4);
  CHECK_THROWS(CsvTable::read("c.csv", "test", false));  // "# points" is then the header, "1,2" has 2 fields vs 1
}
