#include "cvml/geo/control_points.hpp"

#include <algorithm>
#include <cmath>

#include "cvml/common/error.hpp"
#include "cvml/geo/web_mercator.hpp"

namespace cvml::geo {

AffineFit fitAffine(const std::vector<ControlPoint>& points) {
  const std::size_t n = points.size();
  if (n < 3) throw Error("geo", "affine fit needs at least 3 control points, got " + std::to_string(n));
  for (std::size_t i = 0; i < n; ++i) {
    const auto& p = points[i];
    if (!std::isfinite(p.from.x) || !std::isfinite(p.from.y) || !std::isfinite(p.to.x) || !std::isfinite(p.to.y))
      throw Error("geo", "control point " + std::to_string(i) + " is not finite");
  }
  // Centre both frames: the normal equations then decouple the translation and stay well
  // conditioned even for UTM-sized coordinates.
  Vec2 mf{0, 0}, mt{0, 0};
  for (const auto& p : points) {
    mf = mf + p.from;
    mt = mt + p.to;
  }
  mf = (1.0 / n) * mf;
  mt = (1.0 / n) * mt;
  double extent = 0;
  for (const auto& p : points) extent = std::max(extent, std::hypot(p.from.x - mf.x, p.from.y - mf.y));
  for (std::size_t i = 0; i < n; ++i)
    for (std::size_t j = i + 1; j < n; ++j)
      if (std::hypot(points[i].from.x - points[j].from.x, points[i].from.y - points[j].from.y) <=
          1e-12 * std::max(extent, 1.0))
        throw Error("geo", "control points " + std::to_string(i) + " and " + std::to_string(j) + " are duplicates");
  double sxx = 0, sxy = 0, syy = 0, sxu = 0, syu = 0, sxv = 0, syv = 0;
  for (const auto& p : points) {
    const double x = p.from.x - mf.x, y = p.from.y - mf.y;
    const double u = p.to.x - mt.x, v = p.to.y - mt.y;
    sxx += x * x;
    sxy += x * y;
    syy += y * y;
    sxu += x * u;
    syu += y * u;
    sxv += x * v;
    syv += y * v;
  }
  const double det = sxx * syy - sxy * sxy;
  // det / trace^2 is the product/sum^2 of the scatter eigenvalues: ~0 when the points are collinear.
  const double trace = sxx + syy;
  if (!(trace > 0) || det <= 1e-12 * trace * trace)
    throw Error("geo", "control points are collinear: an affine transform is not determined");
  const double a = (syy * sxu - sxy * syu) / det;
  const double b = (sxx * syu - sxy * sxu) / det;
  const double d = (syy * sxv - sxy * syv) / det;
  const double e = (sxx * syv - sxy * sxv) / det;
  AffineFit fit;
  fit.to_from_from = Affine2(a, b, mt.x - a * mf.x - b * mf.y, d, e, mt.y - d * mf.x - e * mf.y);
  double sum2 = 0;
  for (const auto& p : points) {
    const Vec2 q = fit.to_from_from.apply(p.from);
    const double r = std::hypot(q.x - p.to.x, q.y - p.to.y);
    fit.residuals.push_back(r);
    sum2 += r * r;
    fit.max_residual = std::max(fit.max_residual, r);
  }
  fit.rms = std::sqrt(sum2 / n);
  if (n > 3) {
    std::vector<double> sorted = fit.residuals;
    std::nth_element(sorted.begin(), sorted.begin() + n / 2, sorted.end());
    const double median = sorted[n / 2];
    const double floor = 1e-9 * std::max(1.0, extent);
    for (std::size_t i = 0; i < n; ++i)
      if (fit.residuals[i] > std::max(3.0 * median, floor)) fit.outliers.push_back(i);
  }
  return fit;
}

AffineDecomposition decompose(const Affine2& t) {
  AffineDecomposition out;
  out.scale_x = std::hypot(t.a(), t.d());
  out.scale_y = std::hypot(t.b(), t.e());
  out.rotation_deg = std::atan2(t.d(), t.a()) * kRadToDeg;
  out.reflected = t.determinant() < 0;
  // Angle between the axes: 90 deg when orthogonal.
  const double cosang = (t.a() * t.b() + t.d() * t.e()) / (out.scale_x * out.scale_y);
  out.skew_deg = 90.0 - std::acos(std::clamp(cosang, -1.0, 1.0)) * kRadToDeg;
  return out;
}

}  // namespace cvml::geo
