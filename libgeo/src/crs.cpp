#include "cvml/geo/crs.hpp"

#include <ogr_spatialref.h>

#include <cmath>

#include "cvml/common/error.hpp"
#include "cvml/common/text.hpp"
#include "cvml/geo/gdal_support.hpp"

namespace cvml::geo {

namespace {
std::shared_ptr<OGRSpatialReference> makeSrs() {
  initGdal();
  auto srs = std::make_shared<OGRSpatialReference>();
  srs->SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  return srs;
}
}  // namespace

Crs Crs::fromUserInput(std::string_view text) {
  auto srs = makeSrs();
  clearGdalError();
  const std::string s(trim(text));
  if (s.empty() || srs->SetFromUserInput(s.c_str()) != OGRERR_NONE)
    throw Error("geo", "CRS '" + s + "' is not recognised" + (lastGdalError().empty() ? "" : ": " + lastGdalError()));
  srs->SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  return Crs(srs);
}

Crs Crs::fromEpsg(int code) {
  auto srs = makeSrs();
  if (srs->importFromEPSG(code) != OGRERR_NONE)
    throw Error("geo", "EPSG:" + std::to_string(code) + " is not a known CRS");
  srs->SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  return Crs(srs);
}

Crs Crs::fromWkt(std::string_view wkt) {
  auto srs = makeSrs();
  const std::string s(wkt);
  if (srs->importFromWkt(s.c_str()) != OGRERR_NONE) throw Error("geo", "WKT is not a valid CRS");
  srs->SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  return Crs(srs);
}

std::string Crs::wkt() const {
  char* out = nullptr;
  const char* options[] = {"FORMAT=WKT2_2019", nullptr};
  srs_->exportToWkt(&out, options);
  std::string s = out ? out : "";
  CPLFree(out);
  return s;
}

std::string Crs::name() const {
  const char* n = srs_->GetName();
  return n ? n : "";
}

std::optional<int> Crs::epsg() const {
  const char* auth = srs_->GetAuthorityName(nullptr);
  const char* code = srs_->GetAuthorityCode(nullptr);
  if (auth && code && std::string(auth) == "EPSG") return std::stoi(code);
  OGRSpatialReference copy(*srs_);
  if (copy.AutoIdentifyEPSG() == OGRERR_NONE) {
    auth = copy.GetAuthorityName(nullptr);
    code = copy.GetAuthorityCode(nullptr);
    if (auth && code && std::string(auth) == "EPSG") return std::stoi(code);
  }
  return std::nullopt;
}

bool Crs::isGeographic() const {
  return srs_->IsGeographic();
}
bool Crs::isProjected() const {
  return srs_->IsProjected();
}

bool Crs::isSame(const Crs& other) const {
  const char* options[] = {"IGNORE_DATA_AXIS_TO_SRS_AXIS_MAPPING=YES", "CRITERION=EQUIVALENT", nullptr};
  return srs_->IsSame(other.srs_.get(), options);
}

double Crs::linearUnitMetres() const {
  return srs_->GetLinearUnits(nullptr);
}

CrsTransform::CrsTransform(const Crs& source, const Crs& target) {
  initGdal();
  clearGdalError();
  ct_.reset(OGRCreateCoordinateTransformation(&source.ogr(), &target.ogr()));
  if (!ct_) throwGdalError("geo", "no transform from " + source.name() + " to " + target.name());
}

CrsTransform::~CrsTransform() = default;
CrsTransform::CrsTransform(CrsTransform&&) noexcept = default;
CrsTransform& CrsTransform::operator=(CrsTransform&&) noexcept = default;

Vec2 CrsTransform::apply(Vec2 p) const {
  double x = p.x, y = p.y;
  int ok = 0;
  if (!ct_->Transform(1, &x, &y, nullptr, &ok) || !ok || !std::isfinite(x) || !std::isfinite(y))
    throw Error("geo", "cannot transform point (" + formatDouble(p.x) + ", " + formatDouble(p.y) + ")" +
                           (lastGdalError().empty() ? "" : ": " + lastGdalError()));
  return {x, y};
}

void CrsTransform::apply(std::vector<Vec2>& points) const {
  if (points.empty()) return;
  std::vector<double> xs(points.size()), ys(points.size());
  std::vector<int> ok(points.size(), 0);
  for (std::size_t i = 0; i < points.size(); ++i) {
    xs[i] = points[i].x;
    ys[i] = points[i].y;
  }
  ct_->Transform(points.size(), xs.data(), ys.data(), nullptr, ok.data());
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!ok[i] || !std::isfinite(xs[i]) || !std::isfinite(ys[i]))
      throw Error("geo", "cannot transform point " + std::to_string(i) + " (" + formatDouble(points[i].x) + ", " +
                             formatDouble(points[i].y) + ")");
    points[i] = {xs[i], ys[i]};
  }
}

}  // namespace cvml::geo
