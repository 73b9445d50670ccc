#include <catch2/catch.hpp>
#include <cmath>

#include "cvml/common/error.hpp"
#include "cvml/geo/control_points.hpp"
#include "cvml/geo/utm.hpp"

using namespace cvml::geo;

namespace {
// The seed's five control points for its RobotCar map, UTM 30U (E, N) -> map pixel (col, row)
// (../shared/data/README.md).
const std::vector<ControlPoint> kSeedGcps = {
    {{619400, 5736195}, {900, 900}},     {{619400, 5734600}, {492, 18168}}, {{620795, 5736195}, {15966, 1260}},
    {{620795, 5734600}, {15553, 18528}}, {{620100, 5735400}, {8255, 9688}},
};
}  // namespace

TEST_CASE("the seed's RobotCar map is a north-up Web Mercator image", "[gcp]") {
  const AffineFit fit = fitAffine(kSeedGcps);
  CHECK(fit.rms <= 1.5);
  CHECK(fit.residuals.size() == 5);
  const Affine2 utm_from_pixel = fit.to_from_from.inverse();
  const AffineDecomposition d = decompose(utm_from_pixel);
  CHECK(d.scale_x == Approx(0.0926).margin(5e-5));
  CHECK(d.scale_y == Approx(0.0923).margin(5e-5));
  CHECK(d.reflected);  // rows go south
  // The image's +x axis is true east; in the UTM grid it points gamma counter-clockwise of grid
  // east, so the fitted rotation is the grid convergence at the map centre.
  const Vec2 centre = utm_from_pixel.apply({10000, 8500});
  double gamma = 0;
  wgs84FromUtm(parseUtmZone("30U"), centre.x, centre.y, &gamma);
  CHECK(std::abs(d.rotation_deg - gamma) <= 0.1);
  CHECK(std::abs(d.skew_deg) <= 0.1);
}

TEST_CASE("an exact affine is recovered from noiseless points", "[gcp]") {
  const Affine2 truth(0.7, -0.2, 1234.5, 0.15, 0.9, -77.0);
  std::vector<ControlPoint> pts;
  for (double x : {0.0, 100.0, 250.0})
    for (double y : {0.0, 80.0, 300.0}) pts.push_back({{x, y}, truth.apply({x, y})});
  const AffineFit fit = fitAffine(pts);
  for (int i = 0; i < 6; ++i) CHECK(fit.to_from_from.coefficients()[i] == Approx(truth.coefficients()[i]).margin(1e-9));
  CHECK(fit.rms < 1e-9);
  // One gross outlier is flagged.
  pts[4].to.x += 50;
  const AffineFit bad = fitAffine(pts);
  REQUIRE(bad.outliers.size() >= 1);
  CHECK(bad.outliers[0] == 4);
}

TEST_CASE("degenerate control point sets are refused", "[gcp]") {
  CHECK_THROWS_WITH(fitAffine({{{0, 0}, {0, 0}}, {{1, 1}, {1, 1}}}),
                    "geo: affine fit needs at least 3 control points, got 2");
  CHECK_THROWS_WITH(fitAffine({{{0, 0}, {0, 0}}, {{1, 1}, {1, 1}}, {{2, 2}, {5, 1}}}),
                    "geo: control points are collinear: an affine transform is not determined");
  CHECK_THROWS_WITH(fitAffine({{{0, 0}, {0, 0}}, {{1, 0}, {1, 1}}, {{1, 0}, {5, 1}}, {{0, 1}, {0, 2}}}),
                    "geo: control points 1 and 2 are duplicates");
}
