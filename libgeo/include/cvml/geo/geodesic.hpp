#pragma once
// Geodesics on the WGS84 ellipsoid (GeographicLib, exact to round-off): the one place cvml
// measures distances and bearings on the Earth (pose headings from GPS tracks, the sampler's metres
// per pixel along a heading, the stitch report's ground resolution).
//
// Conventions: latitude/longitude in degrees (LatLon, as in web_mercator.hpp); azimuths in degrees
// clockwise from true north, in (-180, 180]; distances in metres.

#include "cvml/geo/web_mercator.hpp"

namespace cvml::geo {

struct GeodesicLine {
  double distance_m = 0;
  double azimuth1_deg = 0;  // at `from`, towards `to`
  double azimuth2_deg = 0;  // at `to`, continuing away from `from` (the bearing of arrival)
};

// The shortest geodesic from `from` to `to`.
GeodesicLine geodesicInverse(LatLon from, LatLon to);

// The point `distance_m` from `from` along the geodesic that starts at `azimuth_deg`.
LatLon geodesicDirect(LatLon from, double azimuth_deg, double distance_m);

}  // namespace cvml::geo
