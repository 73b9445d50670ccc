#include "cvml/geo/web_mercator.hpp"

#include <cmath>
#include <string>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml::geo {

namespace {
void checkZoom(int zoom, double scale) {
  if (zoom < 0 || zoom > 30) throw Error("geo", "zoom " + std::to_string(zoom) + " is outside [0, 30]");
  if (!(scale > 0) || !std::isfinite(scale))
    throw Error("geo", "map scale " + formatDouble(scale) + " must be positive");
}
}  // namespace

Vec2 mercatorFromWgs84(LatLon p) {
  if (!std::isfinite(p.lat_deg) || !std::isfinite(p.lon_deg)) throw Error("geo", "latitude/longitude must be finite");
  if (std::abs(p.lat_deg) > kMaxLatitudeDeg)
    throw Error("geo",
                "latitude " + formatDouble(p.lat_deg) + " is beyond the Web Mercator limit of +-85.0511287798 degrees");
  if (std::abs(p.lon_deg) > 180.0)
    throw Error("geo", "longitude " + formatDouble(p.lon_deg) + " is outside [-180, 180]");
  const double lat = p.lat_deg * kDegToRad;
  // asinh(tan(lat)) == ln(tan(pi/4 + lat/2)), better conditioned near the equator.
  return {kWgs84SemiMajorM * p.lon_deg * kDegToRad, kWgs84SemiMajorM * std::asinh(std::tan(lat))};
}

LatLon wgs84FromMercator(Vec2 m) {
  constexpr double kSlack = 1e-3;
  if (!std::isfinite(m.x) || !std::isfinite(m.y) || std::abs(m.x) > kWebMercatorHalfExtentM + kSlack ||
      std::abs(m.y) > kWebMercatorHalfExtentM + kSlack)
    throw Error("geo",
                "Web Mercator point (" + formatDouble(m.x) + ", " + formatDouble(m.y) + ") is outside the map square");
  return {std::atan(std::sinh(m.y / kWgs84SemiMajorM)) * kRadToDeg, m.x / kWgs84SemiMajorM * kRadToDeg};
}

double worldSizePx(int zoom, double scale) {
  checkZoom(zoom, scale);
  return kTileSizePx * std::ldexp(1.0, zoom) * scale;
}

double mercatorMetresPerPixel(int zoom, double scale) {
  return 2.0 * kWebMercatorHalfExtentM / worldSizePx(zoom, scale);
}

Vec2 globalPixelFromMercator(Vec2 m, int zoom, double scale) {
  const double k = worldSizePx(zoom, scale) / (2.0 * kWebMercatorHalfExtentM);
  return {(m.x + kWebMercatorHalfExtentM) * k, (kWebMercatorHalfExtentM - m.y) * k};
}

Vec2 mercatorFromGlobalPixel(Vec2 px, int zoom, double scale) {
  const double res = mercatorMetresPerPixel(zoom, scale);
  return {px.x * res - kWebMercatorHalfExtentM, kWebMercatorHalfExtentM - px.y * res};
}

Vec2 globalPixelFromWgs84(LatLon p, int zoom, double scale) {
  return globalPixelFromMercator(mercatorFromWgs84(p), zoom, scale);
}

LatLon wgs84FromGlobalPixel(Vec2 px, int zoom, double scale) {
  return wgs84FromMercator(mercatorFromGlobalPixel(px, zoom, scale));
}

double groundResolution(double lat_deg, int zoom, double scale) {
  if (!std::isfinite(lat_deg) || std::abs(lat_deg) > kMaxLatitudeDeg)
    throw Error("geo",
                "latitude " + formatDouble(lat_deg) + " is beyond the Web Mercator limit of +-85.0511287798 degrees");
  return mercatorMetresPerPixel(zoom, scale) * std::cos(lat_deg * kDegToRad);
}

GeoTransform staticMapGeoTransform(LatLon centre, int zoom, int width, int height, int scale) {
  if (width <= 0 || height <= 0 || scale <= 0) throw Error("geo", "static map size and scale must be positive");
  const Vec2 c = mercatorFromWgs84(centre);
  const double res = mercatorMetresPerPixel(zoom, scale);
  const double half_w = 0.5 * width * scale * res;
  const double half_h = 0.5 * height * scale * res;
  return GeoTransform::northUp(c.x - half_w, c.y + half_h, res, res);
}

}  // namespace cvml::geo
