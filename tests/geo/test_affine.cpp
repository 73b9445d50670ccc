#include <catch2/catch.hpp>

#include "cvml/common/error.hpp"
#include "cvml/geo/affine.hpp"

using namespace cvml::geo;

TEST_CASE("GDAL geotransform ordering and the pixel-corner convention", "[affine]") {
  // A north-up 0.5 m raster whose top-left corner is at (1000, 2000).
  const GeoTransform gt = GeoTransform::fromGdal({1000, 0.5, 0, 2000, 0, -0.5});
  const Vec2 corner = gt.worldFromPixel({0, 0});
  CHECK(corner.x == 1000);
  CHECK(corner.y == 2000);
  const Vec2 centre00 = gt.worldFromPixel({0.5, 0.5});
  CHECK(centre00.x == 1000.25);
  CHECK(centre00.y == 1999.75);
  const Vec2 px = gt.pixelFromWorld({1010, 1990});
  CHECK(px.x == Approx(20));
  CHECK(px.y == Approx(20));
  const auto back = gt.toGdal();
  CHECK(back == std::array<double, 6>{1000, 0.5, 0, 2000, 0, -0.5});
  CHECK(GeoTransform::northUp(1000, 2000, 0.5, 0.5).toGdal() == back);
}

TEST_CASE("compose and inverse", "[affine]") {
  const Affine2 b_from_a = Affine2::rotation(0.3) * Affine2::scaling(2, 3);
  const Affine2 c_from_b = Affine2::translation(5, -7);
  const Affine2 c_from_a = c_from_b * b_from_a;
  const Vec2 x{1.5, -2.25};
  const Vec2 direct = c_from_b.apply(b_from_a.apply(x));
  CHECK(c_from_a.apply(x).x == Approx(direct.x));
  CHECK(c_from_a.apply(x).y == Approx(direct.y));
  const Affine2 id = c_from_a.inverse() * c_from_a;
  CHECK(id.a() == Approx(1));
  CHECK(id.b() == Approx(0).margin(1e-15));
  CHECK(id.c() == Approx(0).margin(1e-14));
  CHECK(id.e() == Approx(1));
  CHECK_THROWS_AS(Affine2(1, 2, 0, 2, 4, 0).inverse(), cvml::Error);
  // Rotation is counter-clockwise in a y-up frame.
  const Vec2 r = Affine2::rotation(1.5707963267948966).apply({1, 0});
  CHECK(r.x == Approx(0).margin(1e-15));
  CHECK(r.y == Approx(1));
}
