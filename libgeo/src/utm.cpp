#include "cvml/geo/utm.hpp"

#include <GeographicLib/UTMUPS.hpp>
#include <cctype>
#include <cmath>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"

namespace cvml::geo {

namespace GL = GeographicLib;

std::string UtmZone::toString() const {
  if (zone == 0) return north ? "UPSN" : "UPSS";
  return std::to_string(zone) + (north ? "N" : "S");
}

int UtmZone::epsg() const {
  if (zone == 0) return north ? 32661 : 32761;
  return (north ? 32600 : 32700) + zone;
}

UtmZone parseUtmZone(std::string_view text) {
  std::string s;
  for (char c : trim(text)) s.push_back(static_cast<char>(std::toupper(static_cast<unsigned char>(c))));
  const auto bad = [&]() {
    return Error("geo", "UTM zone '" + std::string(text) +
                            "': expected e.g. 30U (zone + latitude band), 30N / 30S "
                            "(hemisphere) or UPSN / UPSS");
  };
  if (s == "UPSN" || s == "UPS-N") return {0, true};
  if (s == "UPSS" || s == "UPS-S") return {0, false};
  std::size_t i = 0;
  while (i < s.size() && std::isdigit(static_cast<unsigned char>(s[i]))) ++i;
  if (i == 0 || i > 2) throw bad();
  const int zone = std::stoi(s.substr(0, i));
  if (zone < 1 || zone > 60) throw bad();
  if (i == s.size()) return {zone, true};
  if (i + 1 != s.size()) throw bad();
  const char band = s[i];
  if (band == 'N') return {zone, true};
  if (band == 'S') return {zone, false};
  if (band >= 'C' && band <= 'M' && band != 'I') return {zone, false};
  if (band >= 'N' && band <= 'X' && band != 'O') return {zone, true};
  throw bad();
}

namespace {
void checkLatLon(LatLon p) {
  if (!std::isfinite(p.lat_deg) || !std::isfinite(p.lon_deg) || std::abs(p.lat_deg) > 90 || std::abs(p.lon_deg) > 180)
    throw Error("geo", "latitude/longitude (" + formatDouble(p.lat_deg) + ", " + formatDouble(p.lon_deg) +
                           ") is not a valid WGS84 position");
}

UtmPoint forward(LatLon p, int setzone) {
  checkLatLon(p);
  UtmPoint out;
  int zone = 0;
  bool northp = true;
  try {
    GL::UTMUPS::Forward(p.lat_deg, p.lon_deg, zone, northp, out.easting_m, out.northing_m, out.convergence_deg,
                        out.scale, setzone);
  } catch (const GL::GeographicErr& e) {
    throw Error("geo", std::string("UTM projection failed: ") + e.what());
  }
  out.zone = {zone, northp};
  return out;
}
}  // namespace

UtmZone standardUtmZone(LatLon p) {
  checkLatLon(p);
  return {GL::UTMUPS::StandardZone(p.lat_deg, p.lon_deg), p.lat_deg >= 0};
}

UtmPoint utmFromWgs84(LatLon p) {
  return forward(p, GL::UTMUPS::STANDARD);
}

UtmPoint utmFromWgs84(LatLon p, UtmZone zone) {
  if (zone.zone < 0 || zone.zone > 60)
    throw Error("geo", "UTM zone " + std::to_string(zone.zone) + " is outside 0..60");
  const bool point_north = p.lat_deg >= 0;
  if (point_north != zone.north)
    throw Error("geo", "latitude " + formatDouble(p.lat_deg) + " is not in the hemisphere of zone " + zone.toString());
  return forward(p, zone.zone);
}

LatLon wgs84FromUtm(UtmZone zone, double easting_m, double northing_m, double* convergence_deg, double* scale) {
  if (!std::isfinite(easting_m) || !std::isfinite(northing_m))
    throw Error("geo", "UTM easting/northing must be finite");
  LatLon out;
  double gamma = 0, k = 1;
  try {
    GL::UTMUPS::Reverse(zone.zone, zone.north, easting_m, northing_m, out.lat_deg, out.lon_deg, gamma, k);
  } catch (const GL::GeographicErr& e) {
    throw Error("geo", "UTM zone " + zone.toString() + " point (" + formatDouble(easting_m) + ", " +
                           formatDouble(northing_m) + "): " + e.what());
  }
  if (convergence_deg) *convergence_deg = gamma;
  if (scale) *scale = k;
  return out;
}

}  // namespace cvml::geo
