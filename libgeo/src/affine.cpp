#include "cvml/geo/affine.hpp"

#include <cmath>
#include <cstdio>

#include "cvml/common/error.hpp"

namespace cvml::geo {

Affine2 Affine2::rotation(double angle_rad) {
  const double c = std::cos(angle_rad), s = std::sin(angle_rad);
  return {c, -s, 0, s, c, 0};
}

Affine2 Affine2::fromGdal(const std::array<double, 6>& gt) {
  return {gt[1], gt[2], gt[0], gt[4], gt[5], gt[3]};
}

std::array<double, 6> Affine2::toGdal() const {
  return {m_[2], m_[0], m_[1], m_[5], m_[3], m_[4]};
}

Affine2 Affine2::operator*(const Affine2& r) const {
  const auto& l = m_;
  const auto& q = r.m_;
  return {l[0] * q[0] + l[1] * q[3], l[0] * q[1] + l[1] * q[4], l[0] * q[2] + l[1] * q[5] + l[2],
          l[3] * q[0] + l[4] * q[3], l[3] * q[1] + l[4] * q[4], l[3] * q[2] + l[4] * q[5] + l[5]};
}

Affine2 Affine2::inverse() const {
  const double det = determinant();
  if (!std::isfinite(det) || std::abs(det) < 1e-300)
    throw Error("geo", "affine transform " + toString() + " is singular");
  const double ia = m_[4] / det, ib = -m_[1] / det, id = -m_[3] / det, ie = m_[0] / det;
  return {ia, ib, -(ia * m_[2] + ib * m_[5]), id, ie, -(id * m_[2] + ie * m_[5])};
}

std::string Affine2::toString() const {
  char buf[256];
  std::snprintf(buf, sizeof buf, "[%.17g %.17g %.17g; %.17g %.17g %.17g]", m_[0], m_[1], m_[2], m_[3], m_[4], m_[5]);
  return buf;
}

GeoTransform::GeoTransform(const Affine2& world_from_pixel)
    : world_from_pixel_(world_from_pixel), pixel_from_world_(world_from_pixel.inverse()) {}

}  // namespace cvml::geo
