#include <catch2/catch.hpp>
#include <cmath>

#include "cvml/common/prng.hpp"
#include "cvml/geo/utm.hpp"
#include "cvml/geo/web_mercator.hpp"

using namespace cvml::geo;

TEST_CASE("latitudes beyond the Web Mercator limit are refused", "[mercator]") {
  CHECK_THROWS_WITH(mercatorFromWgs84({85.05112878, 0}),
                    "geo: latitude 85.05112878 is beyond the Web Mercator limit of "
                    "+-85.0511287798 degrees");
  CHECK_THROWS(mercatorFromWgs84({-85.05112878, 10}));
  CHECK_THROWS(mercatorFromWgs84({10, 180.5}));
  CHECK_THROWS(groundResolution(86, 20));
  const Vec2 top = mercatorFromWgs84({kMaxLatitudeDeg, 0});
  CHECK(top.y == Approx(kWebMercatorHalfExtentM).epsilon(1e-12));
  CHECK_THROWS(wgs84FromMercator({0, kWebMercatorHalfExtentM + 1}));
}

TEST_CASE("ground resolution at Oxford, zoom 20", "[mercator]") {
  const double r = groundResolution(51.75, 20, 1);
  CHECK(std::abs(r - 0.0924) <= 1e-4);
  CHECK(std::abs(r - 0.09240351462361521) <= 1e-4);  // the seed's constant
  CHECK(groundResolution(51.75, 20, 2) == Approx(r / 2).epsilon(1e-15));
  CHECK(groundResolution(0, 0) == Approx(2 * kPi * 6378137.0 / 256).epsilon(1e-15));
}

TEST_CASE("global pixels: closed forms at zoom 0 and slippy tiles", "[mercator]") {
  const Vec2 c = globalPixelFromWgs84({0, 0}, 0);
  CHECK(c.x == Approx(128).margin(1e-9));
  CHECK(c.y == Approx(128).margin(1e-9));
  const Vec2 nw = globalPixelFromWgs84({kMaxLatitudeDeg, -180}, 3, 2);
  CHECK(nw.x == Approx(0).margin(1e-9));
  CHECK(nw.y == Approx(0).margin(1e-6));
  CHECK(worldSizePx(20, 2) == 256.0 * 1048576 * 2);
  // Slippy-map tile of Oxford at zoom 20 (OSM wiki formula: x = (lon+180)/360*2^z,
  // y = (1 - asinh(tan(lat))/pi)/2*2^z).
  const double lat = 51.7566, lon = -1.2599;
  const Vec2 px = globalPixelFromWgs84({lat, lon}, 20);
  const double n = std::ldexp(1.0, 20);
  CHECK(px.x / 256 == Approx((lon + 180) / 360 * n).epsilon(1e-14));
  CHECK(px.y / 256 == Approx((1 - std::asinh(std::tan(lat * kDegToRad)) / kPi) / 2 * n).epsilon(1e-14));
}

TEST_CASE("static map geotransform: centre at the image centre, exact pixel size", "[mercator]") {
  const LatLon centre{40.7496417954, -73.981897008};
  for (int scale : {1, 2}) {
    const GeoTransform gt = staticMapGeoTransform(centre, 20, 640, 640, scale);
    const Vec2 mid = gt.worldFromPixel({320.0 * scale, 320.0 * scale});
    const Vec2 m = mercatorFromWgs84(centre);
    CHECK(mid.x == Approx(m.x).margin(1e-6));
    CHECK(mid.y == Approx(m.y).margin(1e-6));
    const auto g = gt.toGdal();
    CHECK(g[1] == Approx(mercatorMetresPerPixel(20, scale)).epsilon(1e-15));
    CHECK(g[5] == -g[1]);
    CHECK(g[2] == 0);
    CHECK(g[4] == 0);
  }
  // VIGOR's corrected New York resolution (0.113248 m/px, ../shared/data/README.md) is the
  // zoom-20 ground resolution at New York's latitude to within 0.2%.
  CHECK(groundResolution(centre.lat_deg, 20, 1) == Approx(0.113248).epsilon(2e-3));
}

TEST_CASE("round trip lat/lon -> 3857 -> pixel -> 3857 -> lat/lon over 10^4 points", "[mercator]") {
  cvml::Pcg32 rng(2022, 10);
  double worst = 0;
  for (int i = 0; i < 10000; ++i) {
    const LatLon p{rng.uniform(-85.05, 85.05), rng.uniform(-180, 180)};
    const int zoom = static_cast<int>(rng.uniformInt(23));
    const double scale = rng.uniformInt(2) ? 2.0 : 1.0;
    const Vec2 px = globalPixelFromMercator(mercatorFromWgs84(p), zoom, scale);
    const LatLon q = wgs84FromMercator(mercatorFromGlobalPixel(px, zoom, scale));
    worst = std::max({worst, std::abs(q.lat_deg - p.lat_deg), std::abs(q.lon_deg - p.lon_deg)});
  }
  CHECK(worst <= 1e-9);
}

TEST_CASE("UTM zone parsing and grid convergence at Oxford", "[utm]") {
  CHECK(parseUtmZone("30U") == UtmZone{30, true});
  CHECK(parseUtmZone("30n") == UtmZone{30, true});
  CHECK(parseUtmZone("56S") == UtmZone{56, false});
  CHECK(parseUtmZone("19F") == UtmZone{19, false});
  CHECK(parseUtmZone("UPSS") == UtmZone{0, false});
  CHECK(parseUtmZone("30U").epsg() == 32630);
  CHECK(UtmZone{56, false}.epsg() == 32756);
  CHECK_THROWS(parseUtmZone("61N"));
  CHECK_THROWS(parseUtmZone("30I"));
  CHECK_THROWS(parseUtmZone("x"));
  const UtmPoint oxford = utmFromWgs84({51.7566, -1.2599}, parseUtmZone("30U"));
  CHECK(oxford.convergence_deg == Approx(1.37).margin(0.01));
  // A vehicle driving due true north drives 1.37 deg counter-clockwise of grid north.
  CHECK(gridHeadingFromTrueHeading(0.0, oxford.convergence_deg) == Approx(-1.3668).margin(1e-3));
  CHECK(trueHeadingFromGridHeading(gridHeadingFromTrueHeading(123.0, 1.37), 1.37) == 123.0);
}

TEST_CASE("convergence sign agrees with the geometry of grid north", "[utm]") {
  // Walk 1 km due true north from Oxford: the grid bearing of that step is -gamma.
  const LatLon a{51.7566, -1.2599};
  const LatLon b{51.7566 + 1000.0 / 111250.0, -1.2599};
  const UtmPoint ua = utmFromWgs84(a), ub = utmFromWgs84(b);
  const double grid_bearing = std::atan2(ub.easting_m - ua.easting_m, ub.northing_m - ua.northing_m) * kRadToDeg;
  CHECK(grid_bearing == Approx(gridHeadingFromTrueHeading(0.0, ua.convergence_deg)).margin(0.01));
}
