#pragma once
// Coordinate reference systems and transforms between any two of them, through GDAL/PROJ.
//
// AXIS ORDER: every Crs is created with OAMS_TRADITIONAL_GIS_ORDER, so a point is always
// (x, y) = (easting, northing) for projected CRSs and (x, y) = (LONGITUDE, latitude) in degrees
// for geographic ones -- whatever the authority's official axis order (EPSG:4326 is officially
// lat, lon). Vec2 values crossing this API follow that rule.
//
// Thread safety: Crs is immutable and may be shared. A CrsTransform holds a PROJ context-bound
// object: use one per thread.

#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "cvml/geo/affine.hpp"

class OGRSpatialReference;
class OGRCoordinateTransformation;

namespace cvml::geo {

class Crs {
 public:
  // "EPSG:32630", "EPSG:3857", a WKT string, a PROJ string ("+proj=utm +zone=30 ...") or a
  // path to a .prj / WKT file -- anything OGRSpatialReference::SetFromUserInput takes.
  static Crs fromUserInput(std::string_view text);
  static Crs fromEpsg(int code);
  static Crs fromWkt(std::string_view wkt);

  // WKT2 (2019) text, as GDAL writes into GeoTIFFs.
  std::string wkt() const;
  std::string name() const;
  // The EPSG code when the CRS is (identified as) an EPSG one.
  std::optional<int> epsg() const;
  bool isGeographic() const;
  bool isProjected() const;
  // Same CRS, ignoring axis-order metadata and names.
  bool isSame(const Crs& other) const;
  // Linear unit of a projected CRS in metres (1 for metre-based CRSs).
  double linearUnitMetres() const;

  const OGRSpatialReference& ogr() const { return *srs_; }

 private:
  explicit Crs(std::shared_ptr<OGRSpatialReference> srs) : srs_(std::move(srs)) {}
  std::shared_ptr<OGRSpatialReference> srs_;
};

class CrsTransform {
 public:
  CrsTransform(const Crs& source, const Crs& target);
  ~CrsTransform();
  CrsTransform(CrsTransform&&) noexcept;
  CrsTransform& operator=(CrsTransform&&) noexcept;

  // Throws cvml::Error("geo", ...) when PROJ cannot transform the point.
  Vec2 apply(Vec2 p) const;
  // In place; throws naming the first point that failed.
  void apply(std::vector<Vec2>& points) const;

 private:
  std::unique_ptr<OGRCoordinateTransformation> ct_;
};

}  // namespace cvml::geo
