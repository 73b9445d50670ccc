// cvml/geo/geodesic.hpp against closed-form and published WGS84 values.
#include <catch2/catch.hpp>

#include "cvml/geo/geodesic.hpp"

using namespace cvml::geo;

TEST_CASE("WGS84 geodesics: meridian and equator arcs, bearings, direct/inverse round trip", "[geodesic]") {
  // One degree of latitude at the equator (the meridian arc; 110574.2727 m) and of longitude
  // along the equator (a * pi / 180 = 111319.4908 m).
  CHECK(geodesicInverse({0, 0}, {1, 0}).distance_m == Approx(110574.2727).margin(1e-3));
  CHECK(geodesicInverse({0, 0}, {0, 1}).distance_m == Approx(6378137.0 * kPi / 180).margin(1e-6));
  // Bearings clockwise from north.
  CHECK(geodesicInverse({0, 0}, {0, 1}).azimuth1_deg == Approx(90));
  CHECK(geodesicInverse({0, 0}, {1, 0}).azimuth1_deg == Approx(0).margin(1e-12));
  CHECK(std::abs(geodesicInverse({51.75, -1.25}, {51.74, -1.25}).azimuth1_deg) == Approx(180));
  // Oxford: 1 m along 37 degrees and back.
  const LatLon o{51.7520, -1.2577};
  const LatLon p = geodesicDirect(o, 37.0, 1.0);
  const GeodesicLine back = geodesicInverse(o, p);
  CHECK(back.distance_m == Approx(1.0).epsilon(1e-8));  // lat/lon doubles: ~1e-9 m of round-off
  CHECK(back.azimuth1_deg == Approx(37.0).epsilon(1e-9));
  // The meridian radius there: 1 m north moves latitude by 1 / M(phi) rad.
  const double e2 = 0.00669437999014132, s = std::sin(o.lat_deg * kDegToRad);
  const double M = 6378137.0 * (1 - e2) / std::pow(1 - e2 * s * s, 1.5);
  CHECK((geodesicDirect(o, 0.0, 1.0).lat_deg - o.lat_deg) * kDegToRad == Approx(1.0 / M).epsilon(1e-6));
}
