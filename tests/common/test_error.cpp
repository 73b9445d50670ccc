#include <catch2/catch.hpp>

#include "cvml/common/error.hpp"

TEST_CASE("errors start with the component and stay on one line", "[error]") {
  const cvml::Error e("stitch", "tile tiles/a.png: no georeference\nsecond line");
  CHECK(std::string(e.what()) == "stitch: tile tiles/a.png: no georeference second line");
  CHECK(e.component() == "stitch");
  CHECK_THROWS_AS(cvml::require(false, "x", "y"), cvml::Error);
  CHECK_NOTHROW(cvml::require(true, "x", "y"));
}
