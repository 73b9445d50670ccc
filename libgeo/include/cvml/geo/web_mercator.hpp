#pragma once
// WGS84 <-> Web Mercator (EPSG:3857) <-> global map pixels, and the Static Maps image convention.
//
// Frames and units:
// - LatLon: WGS84 geodetic latitude and longitude in DEGREES (lat north-positive, lon east-positive).
// - Web Mercator metres (EPSG:3857, "Pseudo-Mercator"): spherical Mercator on the WGS84 semi-major
//   axis R = 6378137 m applied to geodetic coordinates: x = R*lon_rad, y = R*ln(tan(pi/4 + lat/2)).
//   x east, y north; |x|, |y| <= pi*R = 20037508.342789244 m.
// - Global pixels at zoom z and scale s: the whole world is a square of W = 256 * 2^z * s pixels,
//   x to the right from longitude -180, y DOWN from the top edge (y_3857 = +pi*R). Pixel (0,0)
//   is the top-left corner of the top-left pixel (GDAL's convention; see affine.hpp).
// - Latitudes beyond +-kMaxLatitudeDeg (= atan(sinh(pi)), 85.0511287798066 deg) have no Web
//   Mercator coordinate inside the map square and are refused with a cvml::Error.

#include "cvml/geo/affine.hpp"

namespace cvml::geo {

inline constexpr double kPi = 3.14159265358979323846;
inline constexpr double kDegToRad = kPi / 180.0;
inline constexpr double kRadToDeg = 180.0 / kPi;
inline constexpr double kWgs84SemiMajorM = 6378137.0;
inline constexpr double kWebMercatorHalfExtentM = kPi * kWgs84SemiMajorM;  // 20037508.342789244
inline constexpr double kMaxLatitudeDeg = 85.05112877980659;               // atan(sinh(pi)) in deg
inline constexpr double kTileSizePx = 256.0;

struct LatLon {
  double lat_deg = 0.0;
  double lon_deg = 0.0;
};

// Web Mercator metres of a WGS84 point. Throws cvml::Error("geo", ...) for |lat| > kMaxLatitudeDeg,
// |lon| > 180 or a non-finite input.
Vec2 mercatorFromWgs84(LatLon p);
// WGS84 of Web Mercator metres. Throws outside the map square (|x| or |y| > pi*R, 1 mm slack).
LatLon wgs84FromMercator(Vec2 m);

// Side of the world map in pixels: 256 * 2^zoom * scale. zoom in [0, 30], scale > 0.
double worldSizePx(int zoom, double scale = 1.0);
// Web Mercator metres per global pixel at that zoom and scale (the same everywhere on the map).
double mercatorMetresPerPixel(int zoom, double scale = 1.0);

Vec2 globalPixelFromMercator(Vec2 m, int zoom, double scale = 1.0);
Vec2 mercatorFromGlobalPixel(Vec2 px, int zoom, double scale = 1.0);
Vec2 globalPixelFromWgs84(LatLon p, int zoom, double scale = 1.0);
LatLon wgs84FromGlobalPixel(Vec2 px, int zoom, double scale = 1.0);

// True ground distance per pixel at a latitude: (2*pi*R*cos(lat)) / (256 * 2^zoom * scale),
// metres per pixel on the WGS84 equatorial sphere (Web Mercator's own scale factor is 1/cos(lat)).
double groundResolution(double lat_deg, int zoom, double scale = 1.0);

// The EPSG:3857 georeference of a "static map" image requested as
// center=<lat,lon>&zoom=<z>&size=<width>x<height>&scale=<s> (Google Static Maps convention).
// The returned image is (width*s) x (height*s) pixels; the centre point lies exactly at the
// image's centre, pixel coordinates (width*s/2, height*s/2) -- a pixel corner for even sizes.
// Each image pixel spans mercatorMetresPerPixel(zoom, s) Web Mercator metres, north up.
GeoTransform staticMapGeoTransform(LatLon centre, int zoom, int width, int height, int scale = 1);

}  // namespace cvml::geo
