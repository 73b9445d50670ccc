#include <catch2/catch.hpp>

#include "cvml/common/enum_names.hpp"
#include "cvml/common/error.hpp"

namespace {
enum class Colour { kRed, kGreen, kBlue, kUnnamed };
constexpr cvml::EnumNames<Colour, 3> kColourNames{
    {{"red", Colour::kRed}, {"green", Colour::kGreen}, {"blue", Colour::kBlue}}};
}  // namespace

TEST_CASE("enum names: parse and print through one table, unknown words and values refused", "[enum]") {
  for (const auto& [name, value] : kColourNames) {
    CHECK(cvml::parseEnum(kColourNames, name, "t", "colour") == value);
    CHECK(std::string(cvml::enumName(kColourNames, value)) == name);
  }
  CHECK(cvml::enumChoices(kColourNames) == "red, green or blue");
  CHECK_THROWS_WITH(cvml::parseEnum(kColourNames, "Red", "paint", "colour"),
                    "paint: colour 'Red' is not red, green or blue");
  CHECK_THROWS_WITH(cvml::parseEnum(kColourNames, "", "paint", "colour"), "paint: colour '' is not red, green or blue");
  CHECK_THROWS_AS(cvml::enumName(kColourNames, Colour::kUnnamed), cvml::Error);
  CHECK(cvml::tryParseEnum(kColourNames, "green") == Colour::kGreen);
  CHECK_FALSE(cvml::tryParseEnum(kColourNames, "Green").has_value());
  constexpr cvml::EnumNames<Colour, 1> one{{{"red", Colour::kRed}}};
  CHECK(cvml::enumChoices(one) == "red");
}
