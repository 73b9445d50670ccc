#pragma once
// UTM / UPS through GeographicLib (Karney's Krüger series, accurate to a few nanometres), with
// grid convergence and point scale, and heading conversions between true and grid north.
//
// Conventions:
// - easting/northing in metres with the standard false origins (500 km; 10,000 km in the south;
//   2,000 km for UPS).
// - Grid convergence gamma (degrees) is GeographicLib's: the bearing of GRID north measured
//   CLOCKWISE from TRUE north. East of the central meridian in the northern hemisphere it is
//   positive (Oxford in zone 30: about +1.37 deg).
// - Headings here are bearings in degrees, 0 = north, clockwise (compass sense):
//     grid_heading = true_heading - gamma,   true_heading = grid_heading + gamma.
// - Point scale k: grid distance / true distance at the point (0.9996 on the central meridian).

#include <string>
#include <string_view>

#include "cvml/geo/web_mercator.hpp"

namespace cvml::geo {

struct UtmZone {
  int zone = 0;       // 1..60 for UTM, 0 for UPS
  bool north = true;  // hemisphere (UPS: north or south pole)

  bool operator==(const UtmZone& o) const { return zone == o.zone && north == o.north; }
  bool operator!=(const UtmZone& o) const { return !(*this == o); }
  // "30N", "30S", "UPSN", "UPSS".
  std::string toString() const;
  // EPSG code of the WGS84 zone: 326zz / 327zz, UPS 32661 / 32761.
  int epsg() const;
};

// Parses "30U" (zone + MGRS latitude band; bands N..X are north, C..M south), "30N"/"30S"
// (hemisphere letter -- note that "30S" means SOUTH here, as in EPSG's names, not band S),
// "30" (north), "UPSN"/"UPSS". Throws cvml::Error("geo", ...) on anything else.
// Ambiguity: band letters N and S coincide with hemisphere letters; we read N as north and S as
// south, which is what both EPSG and GeographicLib's "zone+hemisphere" notation mean.
UtmZone parseUtmZone(std::string_view text);

struct UtmPoint {
  UtmZone zone;
  double easting_m = 0.0;
  double northing_m = 0.0;
  double convergence_deg = 0.0;  // gamma, grid north clockwise from true north
  double scale = 1.0;            // point scale k
};

// The standard zone of a point (with the Norway and Svalbard exceptions; UPS beyond 84N / 80S).
UtmZone standardUtmZone(LatLon p);

// Forward projection in the standard zone.
UtmPoint utmFromWgs84(LatLon p);
// Forward projection in a forced zone (e.g. RobotCar's 30U everywhere in Oxford). The point's
// hemisphere must match the zone's; a zone far from the point is refused (GeographicLib's limit).
UtmPoint utmFromWgs84(LatLon p, UtmZone zone);

// Inverse. Fills convergence and scale at the point when asked.
LatLon wgs84FromUtm(UtmZone zone, double easting_m, double northing_m, double* convergence_deg = nullptr,
                    double* scale = nullptr);

inline double gridHeadingFromTrueHeading(double true_heading_deg, double convergence_deg) {
  return true_heading_deg - convergence_deg;
}
inline double trueHeadingFromGridHeading(double grid_heading_deg, double convergence_deg) {
  return grid_heading_deg + convergence_deg;
}

}  // namespace cvml::geo
