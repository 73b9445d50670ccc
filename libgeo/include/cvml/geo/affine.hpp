#pragma once
// 2-D affine transforms and GDAL geotransforms.
//
// Affine2 maps a point of frame A to frame B:  x_b = a*x_a + b*y_a + c,  y_b = d*x_a + e*y_a + f.
// Name variables by their frames, `b_from_a`, and compose right to left:
//   c_from_a = c_from_b * b_from_a.
//
// Pixel convention (GDAL's, used everywhere in cvml): pixel (0, 0) is the top-left CORNER of the
// top-left pixel; x grows to the right (columns), y grows downwards (rows); the centre of pixel
// (col, row) is at (col + 0.5, row + 0.5).
//
// A GDAL geotransform gt[6] is world_from_pixel with
//   X = gt[0] + col*gt[1] + row*gt[2],   Y = gt[3] + col*gt[4] + row*gt[5],
// i.e. a = gt[1], b = gt[2], c = gt[0], d = gt[4], e = gt[5], f = gt[3].

#include <array>
#include <string>

namespace cvml::geo {

struct Vec2 {
  double x = 0.0;
  double y = 0.0;
};

inline Vec2 operator+(Vec2 p, Vec2 q) {
  return {p.x + q.x, p.y + q.y};
}
inline Vec2 operator-(Vec2 p, Vec2 q) {
  return {p.x - q.x, p.y - q.y};
}
inline Vec2 operator*(double s, Vec2 p) {
  return {s * p.x, s * p.y};
}

class Affine2 {
 public:
  // Identity.
  Affine2() = default;
  Affine2(double a, double b, double c, double d, double e, double f) : m_{a, b, c, d, e, f} {}

  static Affine2 translation(double tx, double ty) { return {1, 0, tx, 0, 1, ty}; }
  static Affine2 scaling(double sx, double sy) { return {sx, 0, 0, 0, sy, 0}; }
  // Rotation by `angle_rad` counter-clockwise in a frame whose y axis points UP (maths frame).
  // In a y-down pixel frame the same matrix turns the picture clockwise on screen.
  static Affine2 rotation(double angle_rad);

  // From / to GDAL's 6-number geotransform (see the header comment for the ordering).
  static Affine2 fromGdal(const std::array<double, 6>& gt);
  std::array<double, 6> toGdal() const;

  Vec2 apply(Vec2 p) const { return {m_[0] * p.x + m_[1] * p.y + m_[2], m_[3] * p.x + m_[4] * p.y + m_[5]}; }
  Vec2 operator*(Vec2 p) const { return apply(p); }
  // The linear part only (for direction vectors).
  Vec2 applyLinear(Vec2 v) const { return {m_[0] * v.x + m_[1] * v.y, m_[3] * v.x + m_[4] * v.y}; }

  // this ∘ rhs: first rhs, then this.
  Affine2 operator*(const Affine2& rhs) const;
  double determinant() const { return m_[0] * m_[4] - m_[1] * m_[3]; }
  // Throws cvml::Error("geo", ...) when singular (|det| below 1e-300 or not finite).
  Affine2 inverse() const;

  double a() const { return m_[0]; }
  double b() const { return m_[1]; }
  double c() const { return m_[2]; }
  double d() const { return m_[3]; }
  double e() const { return m_[4]; }
  double f() const { return m_[5]; }
  const std::array<double, 6>& coefficients() const { return m_; }

  std::string toString() const;

 private:
  std::array<double, 6> m_{1, 0, 0, 0, 1, 0};
};

// A raster's georeference: world_from_pixel (GDAL's geotransform) with its inverse cached.
class GeoTransform {
 public:
  GeoTransform() = default;
  explicit GeoTransform(const Affine2& world_from_pixel);
  static GeoTransform fromGdal(const std::array<double, 6>& gt) { return GeoTransform(Affine2::fromGdal(gt)); }
  // North-up raster: top-left corner (x0, y0), pixel size (dx > 0, dy > 0 in world units), rows
  // going towards smaller y (gt = {x0, dx, 0, y0, 0, -dy}).
  static GeoTransform northUp(double x0, double y0, double dx, double dy) {
    return GeoTransform(Affine2(dx, 0, x0, 0, -dy, y0));
  }

  Vec2 worldFromPixel(Vec2 pixel) const { return world_from_pixel_.apply(pixel); }
  Vec2 pixelFromWorld(Vec2 world) const { return pixel_from_world_.apply(world); }
  const Affine2& world_from_pixel() const { return world_from_pixel_; }
  const Affine2& pixel_from_world() const { return pixel_from_world_; }
  std::array<double, 6> toGdal() const { return world_from_pixel_.toGdal(); }

 private:
  Affine2 world_from_pixel_;
  Affine2 pixel_from_world_;
};

}  // namespace cvml::geo
