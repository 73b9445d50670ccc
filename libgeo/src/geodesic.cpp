#include "cvml/geo/geodesic.hpp"

#include <GeographicLib/Geodesic.hpp>

namespace cvml::geo {

GeodesicLine geodesicInverse(LatLon from, LatLon to) {
  GeodesicLine l;
  GeographicLib::Geodesic::WGS84().Inverse(from.lat_deg, from.lon_deg, to.lat_deg, to.lon_deg, l.distance_m,
                                           l.azimuth1_deg, l.azimuth2_deg);
  return l;
}

LatLon geodesicDirect(LatLon from, double azimuth_deg, double distance_m) {
  LatLon out;
  GeographicLib::Geodesic::WGS84().Direct(from.lat_deg, from.lon_deg, azimuth_deg, distance_m, out.lat_deg,
                                          out.lon_deg);
  return out;
}

}  // namespace cvml::geo
