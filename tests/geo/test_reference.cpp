// cvml's projections against reference values from PROJ's cs2cs and GeographicLib's GeoConvert
// (tests/data/geo/make_reference.sh made reference.csv; the commands are in that script).
#include <catch2/catch.hpp>
#include <cmath>
#include <string>
#include <vector>

#include "cvml/common/text.hpp"
#include "cvml/geo/crs.hpp"
#include "cvml/geo/utm.hpp"
#include "cvml/geo/web_mercator.hpp"
#include "test_support.hpp"

using namespace cvml::geo;

namespace {
struct RefRow {
  std::string name;
  LatLon p;
  bool has_merc = false;
  Vec2 merc;
  std::string zone;
  double e = 0, n = 0, gamma = 0, k = 0;
  bool has_bng = false;
  Vec2 bng;
};

std::vector<RefRow> loadReference() {
  const auto lines = cvml::readLines(cvml::test::dataDir() / "geo/reference.csv", "test");
  std::vector<RefRow> rows;
  for (std::size_t i = 1; i < lines.size(); ++i) {
    const auto f = cvml::split(lines[i], ',');
    REQUIRE(f.size() == 12);
    RefRow r;
    r.name = std::string(f[0]);
    r.p = {cvml::parseDouble(f[1], "t", "lat"), cvml::parseDouble(f[2], "t", "lon")};
    if (!f[3].empty()) {
      r.has_merc = true;
      r.merc = {cvml::parseDouble(f[3], "t", "x"), cvml::parseDouble(f[4], "t", "y")};
    }
    r.zone = std::string(f[5]);
    r.e = cvml::parseDouble(f[6], "t", "e");
    r.n = cvml::parseDouble(f[7], "t", "n");
    r.gamma = cvml::parseDouble(f[8], "t", "gamma");
    r.k = cvml::parseDouble(f[9], "t", "k");
    if (!f[10].empty()) {
      r.has_bng = true;
      r.bng = {cvml::parseDouble(f[10], "t", "be"), cvml::parseDouble(f[11], "t", "bn")};
    }
    rows.push_back(r);
  }
  return rows;
}

UtmZone zoneOf(const std::string& gc) {
  // GeoConvert prints "30n" / "36s" for UTM and "n" / "s" for UPS.
  if (gc == "n") return {0, true};
  if (gc == "s") return {0, false};
  return parseUtmZone(gc);
}
}  // namespace

TEST_CASE("reference table has at least 30 points", "[reference]") {
  CHECK(loadReference().size() >= 30);
}

TEST_CASE("Web Mercator agrees with cs2cs within 1 mm and 1e-9 deg", "[reference]") {
  for (const auto& r : loadReference()) {
    if (!r.has_merc) {
      CHECK_THROWS(mercatorFromWgs84(r.p));
      continue;
    }
    INFO(r.name);
    const Vec2 m = mercatorFromWgs84(r.p);
    CHECK(std::abs(m.x - r.merc.x) <= 1e-3);
    CHECK(std::abs(m.y - r.merc.y) <= 1e-3);
    const LatLon back = wgs84FromMercator(r.merc);
    CHECK(std::abs(back.lat_deg - r.p.lat_deg) <= 1e-9);
    CHECK(std::abs(back.lon_deg - r.p.lon_deg) <= 1e-9);
  }
}

TEST_CASE("UTM/UPS agrees with GeoConvert within 1 mm and 1e-9 deg", "[reference]") {
  for (const auto& r : loadReference()) {
    INFO(r.name);
    const UtmPoint u = utmFromWgs84(r.p);
    CHECK(u.zone == zoneOf(r.zone));
    CHECK(std::abs(u.easting_m - r.e) <= 1e-3);
    CHECK(std::abs(u.northing_m - r.n) <= 1e-3);
    CHECK(std::abs(u.convergence_deg - r.gamma) <= 1e-9);
    CHECK(std::abs(u.scale - r.k) <= 1e-12);
    double gamma = 0, k = 0;
    const LatLon back = wgs84FromUtm(zoneOf(r.zone), r.e, r.n, &gamma, &k);
    CHECK(std::abs(back.lat_deg - r.p.lat_deg) <= 1e-9);
    CHECK(std::abs(back.lon_deg - r.p.lon_deg) <= 1e-9);
    CHECK(std::abs(gamma - r.gamma) <= 1e-9);
  }
}

TEST_CASE("GDAL/PROJ CRS transforms agree with cs2cs and GeoConvert", "[reference]") {
  const Crs wgs84 = Crs::fromEpsg(4326);
  const CrsTransform to3857(wgs84, Crs::fromUserInput("EPSG:3857"));
  const CrsTransform to27700(wgs84, Crs::fromEpsg(27700));
  for (const auto& r : loadReference()) {
    INFO(r.name);
    // Traditional GIS order: x = longitude.
    const Vec2 ll{r.p.lon_deg, r.p.lat_deg};
    if (r.has_merc) {
      const Vec2 m = to3857.apply(ll);
      CHECK(std::abs(m.x - r.merc.x) <= 1e-3);
      CHECK(std::abs(m.y - r.merc.y) <= 1e-3);
    }
    if (r.has_bng) {
      const Vec2 b = to27700.apply(ll);
      CHECK(std::abs(b.x - r.bng.x) <= 1e-3);
      CHECK(std::abs(b.y - r.bng.y) <= 1e-3);
    }
    const UtmZone zone = zoneOf(r.zone);
    const CrsTransform toUtm(wgs84, Crs::fromEpsg(zone.epsg()));
    const Vec2 u = toUtm.apply(ll);
    CHECK(std::abs(u.x - r.e) <= 1e-3);
    CHECK(std::abs(u.y - r.n) <= 1e-3);
    const Vec2 back = CrsTransform(Crs::fromEpsg(zone.epsg()), wgs84).apply({r.e, r.n});
    CHECK(std::abs(back.x - r.p.lon_deg) <= 1e-9);
    CHECK(std::abs(back.y - r.p.lat_deg) <= 1e-9);
  }
}

TEST_CASE("forced zone: RobotCar's 30U across the zone 30/31 border", "[utm]") {
  // 0.000001 E is in zone 31; forced into 30 it must agree with PROJ's EPSG:32630.
  const LatLon p{51.5, 0.000001};
  const UtmPoint forced = utmFromWgs84(p, parseUtmZone("30U"));
  CHECK(forced.zone == UtmZone{30, true});
  const Vec2 ref = CrsTransform(Crs::fromEpsg(4326), Crs::fromEpsg(32630)).apply({p.lon_deg, p.lat_deg});
  CHECK(std::abs(forced.easting_m - ref.x) <= 1e-3);
  CHECK(std::abs(forced.northing_m - ref.y) <= 1e-3);
  CHECK_THROWS(utmFromWgs84({-10.0, -3.0}, parseUtmZone("30U")));
}

TEST_CASE("CRS metadata and axis order", "[crs]") {
  const Crs c = Crs::fromUserInput("EPSG:32630");
  CHECK(c.isProjected());
  CHECK(c.epsg() == 32630);
  CHECK(Crs::fromEpsg(4326).isGeographic());
  CHECK(Crs::fromWkt(c.wkt()).isSame(c));
  CHECK_FALSE(c.isSame(Crs::fromEpsg(3857)));
  CHECK_THROWS_WITH(Crs::fromUserInput("EPSG:999999"), Catch::StartsWith("geo: CRS 'EPSG:999999' is not recognised"));
  // EPSG:4326 is officially (lat, lon); we always take (lon, lat).
  const Vec2 m = CrsTransform(Crs::fromEpsg(4326), Crs::fromEpsg(3857)).apply({-1.2599, 51.7566});
  CHECK(m.x == Approx(-140251.426450).margin(1e-3));
}
