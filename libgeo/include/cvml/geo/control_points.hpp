#pragma once
// Least-squares affine fits from ground control points (GCPs), e.g. UTM (E, N) -> map pixel
// (col, row) for the seed's RobotCar map, or pixel <-> world for `cvml-stitch --gcp`.

#include <string>
#include <vector>

#include "cvml/geo/affine.hpp"

namespace cvml::geo {

struct ControlPoint {
  Vec2 from;  // point in the source frame
  Vec2 to;    // the same point in the target frame
};

struct AffineFit {
  Affine2 to_from_from;           // least-squares target_from_source
  std::vector<double> residuals;  // |to_from_from * from_i - to_i|, target units, per point
  double rms = 0.0;               // sqrt(mean(residual^2)), target units
  double max_residual = 0.0;
  // Points whose residual exceeds max(3 * median residual, 1e-9 * scale) -- for a warning; the fit
  // itself is plain least squares over all points.
  std::vector<std::size_t> outliers;
};

// Needs >= 3 points that are not collinear and pairwise distinct (in the source frame). Throws
// cvml::Error("geo", ...) naming the problem and the point indices (0-based).
AffineFit fitAffine(const std::vector<ControlPoint>& points);

// The geometry of an affine's linear part [a b; d e], read as "image axes in the target frame".
struct AffineDecomposition {
  double scale_x = 0.0;       // |(a, d)|: target units per unit step along source x
  double scale_y = 0.0;       // |(b, e)|: target units per unit step along source y
  double rotation_deg = 0.0;  // direction of source x in the target frame, atan2(d, a), deg,
                              // counter-clockwise from target +x when target y points up
  double skew_deg = 0.0;      // deviation of the two axes from perpendicular
  bool reflected = false;     // det < 0 (normal for y-down pixels -> y-up world)
};
AffineDecomposition decompose(const Affine2& t);

}  // namespace cvml::geo
