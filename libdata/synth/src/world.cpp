#include "cvml/synth/world.hpp"

#include <algorithm>
#include <cmath>

#include "cvml/common/error.hpp"
#include "cvml/common/prng.hpp"
#include "cvml/common/text.hpp"

namespace cvml::synth {

namespace {

double cross(Vec2 a, Vec2 b) {
  return a.x * b.y - a.y * b.x;
}
double dot(Vec2 a, Vec2 b) {
  return a.x * b.x + a.y * b.y;
}
double norm(Vec2 a) {
  return std::hypot(a.x, a.y);
}
Vec2 unit(Vec2 a) {
  return (1.0 / norm(a)) * a;
}
Vec2 perp(Vec2 a) {
  return {-a.y, a.x};
}

ConvexPolygon poly(std::vector<Vec2> pts) {
  ConvexPolygon p;
  p.pts = std::move(pts);
  p.finish();
  return p;
}

ConvexPolygon rect(Vec2 centre, Vec2 u, double half_len, double half_wid) {
  const Vec2 v = perp(u);
  return poly({centre + half_len * u + half_wid * v, centre - half_len * u + half_wid * v,
               centre - half_len * u - half_wid * v, centre + half_len * u - half_wid * v});
}

ConvexPolygon segmentQuad(Vec2 a, Vec2 b, double half_width, double extend = 0.0) {
  const Vec2 u = unit(b - a);
  return rect(0.5 * (a + b), u, 0.5 * norm(b - a) + extend, half_width);
}

ConvexPolygon ngon(Vec2 c, double rx, double ry, int n, double phase = 0.0) {
  std::vector<Vec2> pts;
  for (int k = 0; k < n; ++k) {
    const double t = phase + 2 * geo::kPi * k / n;
    pts.push_back({c.x + rx * std::cos(t), c.y + ry * std::sin(t)});
  }
  return poly(pts);
}

// Separating-axis test for two convex polygons (touching counts as overlap).
bool overlaps(const ConvexPolygon& a, const ConvexPolygon& b, double margin = 0.0) {
  if (a.hi.x + margin < b.lo.x || b.hi.x + margin < a.lo.x || a.hi.y + margin < b.lo.y || b.hi.y + margin < a.lo.y)
    return false;
  for (const ConvexPolygon* p : {&a, &b}) {
    const std::size_t n = p->pts.size();
    for (std::size_t i = 0; i < n; ++i) {
      const Vec2 axis = unit(perp(p->pts[(i + 1) % n] - p->pts[i]));
      double amin = 1e300, amax = -1e300, bmin = 1e300, bmax = -1e300;
      for (const Vec2& q : a.pts) {
        amin = std::min(amin, dot(q, axis));
        amax = std::max(amax, dot(q, axis));
      }
      for (const Vec2& q : b.pts) {
        bmin = std::min(bmin, dot(q, axis));
        bmax = std::max(bmax, dot(q, axis));
      }
      if (amax + margin < bmin || bmax + margin < amin) return false;
    }
  }
  return true;
}

double pointSegmentDistance(Vec2 p, Vec2 a, Vec2 b) {
  const Vec2 ab = b - a;
  const double t = std::clamp(dot(p - a, ab) / std::max(dot(ab, ab), 1e-12), 0.0, 1.0);
  return norm(p - (a + t * ab));
}

// Intersection of lines p + s*u and q + t*v.
Vec2 intersect(Vec2 p, Vec2 u, Vec2 q, Vec2 v) {
  const double den = cross(u, v);
  const double s = cross(q - p, v) / den;
  return p + s * u;
}

Rgb jitter(Rgb c, Pcg32& rng, float amount) {
  const float k = static_cast<float>(1.0 + amount * (rng.uniform01() * 2 - 1));
  return {std::clamp(c.r * k, 0.f, 255.f), std::clamp(c.g * k, 0.f, 255.f), std::clamp(c.b * k, 0.f, 255.f)};
}

const Rgb kRoofPalette[] = {{168, 84, 64},   {120, 116, 112}, {80, 82, 88},   {196, 180, 150},
                            {110, 140, 120}, {220, 218, 210}, {150, 100, 80}, {60, 60, 66}};
const Rgb kWallPalette[] = {{170, 96, 70},   {205, 195, 175}, {235, 232, 224},
                            {120, 140, 160}, {150, 140, 128}, {190, 160, 120}};
const Rgb kCarPalette[] = {{200, 30, 30}, {240, 240, 240}, {20, 20, 24}, {40, 70, 160}, {160, 160, 165}, {90, 110, 60}};
constexpr Rgb kAsphalt{78, 80, 84}, kPavementColour{168, 166, 160}, kMarkingColour{235, 235, 228},
    kGrassColour{84, 128, 62}, kCourtyardColour{178, 170, 152}, kParkingColour{92, 92, 96}, kWaterColour{52, 86, 118},
    kGroundColour{120, 118, 88}, kTrunk{90, 66, 44};

struct Generator {
  const WorldOptions& o;
  Pcg32 rng;
  double m;  // wpx per metre
  Vec2 lo, hi;
  std::vector<Surface> surfaces;
  std::vector<Building> buildings;
  std::vector<Tree> trees;
  std::vector<RoadNode> nodes;
  std::vector<RoadEdge> edges;
  std::vector<std::pair<Vec2, Vec2>> curved;  // curved-road segments
  double curved_half = 0;

  Generator(const WorldOptions& opts, double wpx_per_m) : o(opts), rng(opts.seed, 0xc17e), m(wpx_per_m) {}

  void addSurface(ConvexPolygon p, Material mat, Rgb c, int layer) {
    surfaces.push_back({std::move(p), mat, c, layer});
  }

  bool clearOfCurved(const ConvexPolygon& p, double margin_m) const {
    for (const auto& [a, b] : curved)
      for (const Vec2& q : p.pts)
        if (pointSegmentDistance(q, a, b) < curved_half + margin_m * m) return false;
    if (!curved.empty()) {
      Vec2 c{0, 0};
      for (const Vec2& q : p.pts) c = c + q;
      c = (1.0 / p.pts.size()) * c;
      for (const auto& [a, b] : curved)
        if (pointSegmentDistance(c, a, b) < curved_half + margin_m * m) return false;
    }
    return true;
  }

  void roadEdge(Vec2 a, Vec2 b, double width_m, int lanes, double trim_a_m, double trim_b_m) {
    const double hw = 0.5 * width_m * m, pav = 2.5 * m;
    addSurface(segmentQuad(a, b, hw + pav, pav), Material::kPavement, jitter(kPavementColour, rng, 0.04f), 1);
    addSurface(segmentQuad(a, b, hw, hw), Material::kRoad, jitter(kAsphalt, rng, 0.05f), 2);
    const Vec2 u = unit(b - a), v = perp(u);
    const double len = norm(b - a);
    // Dashed centre line (and lane lines on 4-lane roads), kept out of the junctions.
    std::vector<double> offsets = {0.0};
    if (lanes >= 4) offsets = {0.0, -0.25 * width_m * m, 0.25 * width_m * m};
    const double start = trim_a_m * m, stop = len - trim_b_m * m;
    for (double off : offsets) {
      const double dash = (off == 0.0 ? 3.0 : 2.0) * m, gap = (off == 0.0 ? 5.0 : 7.0) * m;
      for (double s = start; s + dash <= stop; s += dash + gap) {
        const Vec2 p0 = a + s * u + off * v, p1 = a + (s + dash) * u + off * v;
        addSurface(segmentQuad(p0, p1, 0.075 * m), Material::kMarking, kMarkingColour, 3);
      }
    }
    // Solid edge lines.
    for (double side : {-1.0, 1.0}) {
      const Vec2 off = (side * (hw - 0.35 * m)) * v;
      if (stop > start)
        addSurface(segmentQuad(a + start * u + off, a + stop * u + off, 0.06 * m), Material::kMarking, kMarkingColour,
                   3);
    }
  }

  void zebra(Vec2 node, Vec2 toward, double road_width_m, double dist_m) {
    const Vec2 u = unit(toward - node), v = perp(u);
    const Vec2 c = node + (dist_m * m) * u;
    const double hw = 0.5 * road_width_m * m;
    for (double t = -hw + 0.4 * m; t + 0.5 * m <= hw - 0.2 * m; t += 1.0 * m) {
      const Vec2 p = c + (t + 0.25 * m) * v;
      addSurface(rect(p, u, 1.5 * m, 0.25 * m), Material::kMarking, kMarkingColour, 3);
    }
  }

  void grid() {
    std::vector<double> xs, ys;
    const auto spacing = [&] { return rng.uniform(o.block_min_m, o.block_max_m) * m; };
    for (double x = lo.x - rng.uniform(0.3, 0.8) * o.block_max_m * m; x < hi.x + o.block_max_m * m; x += spacing())
      xs.push_back(x);
    for (double y = lo.y - rng.uniform(0.3, 0.8) * o.block_max_m * m; y < hi.y + o.block_max_m * m; y += spacing())
      ys.push_back(y);
    const int nx = static_cast<int>(xs.size()), ny = static_cast<int>(ys.size());
    std::vector<double> colw(nx), roww(ny);
    std::vector<int> coll(nx), rowl(ny);
    for (int i = 0; i < nx; ++i) {
      coll[i] = rng.uniform01() < 0.3 ? 4 : 2;
      colw[i] = coll[i] == 4 ? rng.uniform(12.5, 14.0) : rng.uniform(6.5, 8.0);
    }
    for (int j = 0; j < ny; ++j) {
      rowl[j] = rng.uniform01() < 0.3 ? 4 : 2;
      roww[j] = rowl[j] == 4 ? rng.uniform(12.5, 14.0) : rng.uniform(6.5, 8.0);
    }
    const auto id = [&](int i, int j) { return j * nx + i; };
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i) nodes.push_back({{xs[i] + rng.uniform(-5, 5) * m, ys[j] + rng.uniform(-5, 5) * m}});
    // Junction discs, then the edges.
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i) {
        const double w = std::max(colw[i], roww[j]);
        addSurface(ngon(nodes[id(i, j)].p, (0.5 * w + 2.5) * m, (0.5 * w + 2.5) * m, 20), Material::kPavement,
                   kPavementColour, 1);
        addSurface(ngon(nodes[id(i, j)].p, 0.5 * w * m, 0.5 * w * m, 20), Material::kRoad, kAsphalt, 2);
      }
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i + 1 < nx; ++i) {
        edges.push_back({id(i, j), id(i + 1, j), roww[j], rowl[j]});
        roadEdge(nodes[id(i, j)].p, nodes[id(i + 1, j)].p, roww[j], rowl[j], 0.5 * colw[i] + 2, 0.5 * colw[i + 1] + 2);
      }
    for (int i = 0; i < nx; ++i)
      for (int j = 0; j + 1 < ny; ++j) {
        edges.push_back({id(i, j), id(i, j + 1), colw[i], coll[i]});
        roadEdge(nodes[id(i, j)].p, nodes[id(i, j + 1)].p, colw[i], coll[i], 0.5 * roww[j] + 2, 0.5 * roww[j + 1] + 2);
      }
    // Zebra crossings at some junctions: the same pattern repeats across the city.
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i) {
        if (rng.uniform01() > 0.3) continue;
        const Vec2 c = nodes[id(i, j)].p;
        if (i + 1 < nx) zebra(c, nodes[id(i + 1, j)].p, roww[j], 0.5 * colw[i] + 3.5);
        if (j + 1 < ny) zebra(c, nodes[id(i, j + 1)].p, colw[i], 0.5 * roww[j] + 3.5);
      }
    if (o.curved_roads) curvedRoad();
    for (int j = 0; j + 1 < ny; ++j)
      for (int i = 0; i + 1 < nx; ++i) {
        const Vec2 A = nodes[id(i, j)].p, B = nodes[id(i + 1, j)].p, C = nodes[id(i + 1, j + 1)].p,
                   D = nodes[id(i, j + 1)].p;
        const double tA = (0.5 * roww[j] + 2.5) * m, tB = (0.5 * colw[i + 1] + 2.5) * m,
                     tC = (0.5 * roww[j + 1] + 2.5) * m, tD = (0.5 * colw[i] + 2.5) * m;
        block(A, B, C, D, tA, tB, tC, tD);
        streetTrees(A, B, roww[j]);
        streetTrees(A, D, colw[i]);
      }
  }

  void curvedRoad() {
    const double amp = rng.uniform(0.12, 0.25) * (hi.y - lo.y);
    const double lambda = rng.uniform(0.8, 1.6) * (hi.x - lo.x);
    const double phase = rng.uniform(0, 2 * geo::kPi);
    const double yc = lo.y + rng.uniform(0.35, 0.65) * (hi.y - lo.y);
    const double width = 9.0;
    curved_half = (0.5 * width + 2.0) * m;
    const double step = 4.0 * m;
    Vec2 prev{0, 0};
    bool have = false;
    for (double x = lo.x - 60 * m; x <= hi.x + 60 * m; x += step) {
      const Vec2 p{x, yc + amp * std::sin(2 * geo::kPi * (x - lo.x) / lambda + phase)};
      if (have) {
        curved.push_back({prev, p});
        addSurface(segmentQuad(prev, p, (0.5 * width + 2.0) * m, 0.5 * m), Material::kPavement, kPavementColour, 1);
        addSurface(segmentQuad(prev, p, 0.5 * width * m, 0.6 * m), Material::kRoad, kAsphalt, 2);
      }
      prev = p;
      have = true;
    }
    // Centre dashes every other segment.
    for (std::size_t k = 0; k < curved.size(); k += 2) {
      const auto& [a, b] = curved[k];
      addSurface(segmentQuad(a + 0.1 * (b - a), a + 0.9 * (b - a), 0.075 * m), Material::kMarking, kMarkingColour, 3);
    }
  }

  void streetTrees(Vec2 a, Vec2 b, double road_width_m) {
    if (rng.uniform01() > 0.4) return;
    const Vec2 u = unit(b - a), v = perp(u);
    const double len = norm(b - a), spacing = rng.uniform(10, 13) * m;
    const double species_h = rng.uniform(7, 13), species_r = rng.uniform(2.2, 3.4);
    for (double side : {-1.0, 1.0})
      for (double s = 14 * m; s < len - 14 * m; s += spacing) {
        Tree t;
        t.centre = a + s * u + (side * (0.5 * road_width_m + 1.3) * m) * v;
        t.height_m = species_h * rng.uniform(0.9, 1.1);
        t.radius_m = species_r * rng.uniform(0.9, 1.1);
        t.crown_base_m = 0.35 * t.height_m;
        t.colour = jitter({62, 104, 50}, rng, 0.12f);
        ConvexPolygon disc = ngon(t.centre, t.radius_m * m, t.radius_m * m, 8);
        if (clearOfCurved(disc, 0.0) && !hitsBuilding(disc)) trees.push_back(t);
      }
  }

  bool hitsBuilding(const ConvexPolygon& p, std::size_t from = 0) const {
    for (std::size_t b = from; b < buildings.size(); ++b)
      for (const auto& part : buildings[b].parts)
        if (overlaps(part, p, 0.3 * m)) return true;
    return false;
  }

  bool hitsTree(Vec2 c, double r_wpx) const {
    for (const Tree& t : trees)
      if (norm(t.centre - c) < r_wpx + t.radius_m * m) return true;
    return false;
  }

  void block(Vec2 A, Vec2 B, Vec2 C, Vec2 D, double tA, double tB, double tC, double tD) {
    // Inset each side by its road's half width + pavement; corners are the intersections.
    const Vec2 uAB = unit(B - A), uBC = unit(C - B), uCD = unit(D - C), uDA = unit(A - D);
    // A (north-west), B, C, D go clockwise on screen (x right, y down); the inside of each directed
    // edge is then along +perp(u) = (-u.y, u.x).
    const Vec2 pAB = A + tA * perp(uAB), pBC = B + tB * perp(uBC), pCD = C + tC * perp(uCD), pDA = D + tD * perp(uDA);
    const Vec2 a = intersect(pDA, uDA, pAB, uAB), b = intersect(pAB, uAB, pBC, uBC), c = intersect(pBC, uBC, pCD, uCD),
               d = intersect(pCD, uCD, pDA, uDA);
    ConvexPolygon inner = poly({a, b, c, d});
    if (norm(b - a) < 25 * m || norm(d - a) < 25 * m) return;
    const double roll = rng.uniform01();
    const double bf = o.building_fraction;
    if (roll < bf) {
      addSurface(inner, Material::kCourtyard, jitter(kCourtyardColour, rng, 0.06f), 0);
      buildingsAlong(inner, {a, b, c, d});
    } else if (roll < bf + (1 - bf) * 0.4) {
      addSurface(inner, Material::kGrass, jitter(kGrassColour, rng, 0.08f), 0);
      park(inner, {a, b, c, d});
    } else if (roll < bf + (1 - bf) * 0.75) {
      addSurface(inner, Material::kParking, jitter(kParkingColour, rng, 0.05f), 0);
      parking(inner, {a, b, c, d});
    } else {
      addSurface(inner, Material::kCourtyard, jitter(kCourtyardColour, rng, 0.06f), 0);
      plaza(inner, {a, b, c, d});
    }
  }

  void buildingsAlong(const ConvexPolygon& inner, const std::array<Vec2, 4>& q) {
    const std::size_t first = buildings.size();
    const double style_h = rng.uniform(0.0, 1.0);
    for (int e = 0; e < 4; ++e) {
      const Vec2 P = q[e], Q = q[(e + 1) % 4];
      const Vec2 u = unit(Q - P), inward = perp(u);
      const double len = norm(Q - P);
      double s = rng.uniform(0, 3) * m;
      while (s < len) {
        const double w = rng.uniform(8, 22) * m, dpt = rng.uniform(9, 16) * m;
        const double setback = rng.uniform(0, 1.5) * m;
        const Vec2 centre = P + (s + 0.5 * w) * u + (setback + 0.5 * dpt) * inward;
        s += w + rng.uniform(0, 3.5) * m;
        Building bd;
        bd.parts.push_back(rect(centre, u, 0.5 * w, 0.5 * dpt));
        if (rng.uniform01() < 0.2) {
          const double w2 = 0.5 * w, d2 = rng.uniform(6, 12) * m;
          const Vec2 c2 = centre + (rng.uniform(-0.25, 0.25) * w) * u + (0.5 * dpt + 0.5 * d2 - 0.2 * m) * inward;
          bd.parts.push_back(rect(c2, u, 0.5 * w2, 0.5 * d2));
        }
        bool ok = true;
        for (const auto& part : bd.parts) {
          for (const Vec2& corner : part.pts) ok = ok && inner.contains(corner);
          ok = ok && clearOfCurved(part, 1.0) && !hitsBuilding(part, first);
        }
        if (!ok) continue;
        const double t = rng.uniform01();
        bd.height_m = 4.0 + 36.0 * std::pow(t, 2.6 - 1.4 * style_h);
        bd.roof = jitter(kRoofPalette[rng.uniformInt(8)], rng, 0.1f);
        bd.wall = jitter(kWallPalette[rng.uniformInt(6)], rng, 0.1f);
        buildings.push_back(std::move(bd));
      }
    }
    // A few courtyard trees where there is room.
    Vec2 c{0, 0};
    for (const Vec2& p : q) c = c + 0.25 * p;
    for (int k = 0; k < 3; ++k) {
      Tree t;
      t.centre = c + Vec2{rng.uniform(-12, 12) * m, rng.uniform(-12, 12) * m};
      t.radius_m = rng.uniform(2, 4);
      t.height_m = rng.uniform(6, 14);
      t.crown_base_m = 0.3 * t.height_m;
      t.colour = jitter({70, 110, 52}, rng, 0.12f);
      const ConvexPolygon disc = ngon(t.centre, t.radius_m * m, t.radius_m * m, 8);
      bool inside = true;
      for (const Vec2& p : disc.pts) inside = inside && inner.contains(p);
      if (inside && !hitsBuilding(disc, first) && !hitsTree(t.centre, t.radius_m * m) && clearOfCurved(disc, 0))
        trees.push_back(t);
    }
  }

  void park(const ConvexPolygon& inner, const std::array<Vec2, 4>& q) {
    // A footpath corner to corner, maybe a pond, then trees.
    addSurface(segmentQuad(q[0], q[2], 1.2 * m), Material::kCourtyard, kCourtyardColour, 1);
    std::vector<ConvexPolygon> keep_out;
    Vec2 c{0, 0};
    for (const Vec2& p : q) c = c + 0.25 * p;
    if (rng.uniform01() < 0.35) {
      const ConvexPolygon pond = ngon(c + Vec2{rng.uniform(-8, 8) * m, rng.uniform(-8, 8) * m}, rng.uniform(8, 16) * m,
                                      rng.uniform(6, 12) * m, 28, rng.uniform(0, 1));
      bool inside = true;
      for (const Vec2& p : pond.pts) inside = inside && inner.contains(p);
      if (inside) {
        addSurface(pond, Material::kWater, jitter(kWaterColour, rng, 0.05f), 2);
        keep_out.push_back(pond);
      }
    }
    const int n = static_cast<int>(std::abs(cross(q[1] - q[0], q[3] - q[0])) / (m * m) / 180.0);
    for (int k = 0; k < n; ++k) {
      Tree t;
      const double s = rng.uniform01(), r = rng.uniform01();
      t.centre = q[0] + s * (q[1] - q[0]) + r * (q[3] - q[0]);
      t.radius_m = rng.uniform(2.5, 5.0);
      t.height_m = rng.uniform(7, 18);
      t.crown_base_m = rng.uniform(0.25, 0.45) * t.height_m;
      t.colour = jitter({58, 98, 46}, rng, 0.15f);
      const ConvexPolygon disc = ngon(t.centre, t.radius_m * m, t.radius_m * m, 8);
      bool ok = true;
      for (const Vec2& p : disc.pts) ok = ok && inner.contains(p);
      for (const auto& ko : keep_out) ok = ok && !overlaps(ko, disc);
      if (ok && !hitsTree(t.centre, t.radius_m * m * 0.8) && clearOfCurved(disc, 0)) trees.push_back(t);
    }
  }

  void parking(const ConvexPolygon& inner, const std::array<Vec2, 4>& q) {
    const Vec2 u = unit(q[1] - q[0]), v = perp(u);
    const double len = norm(q[1] - q[0]), depth = norm(q[3] - q[0]);
    const double stall_w = 2.5 * m, stall_l = 5.0 * m, aisle = 6.5 * m;
    for (double row = 1.0 * m; row + 2 * stall_l + aisle < depth; row += 2 * stall_l + aisle + 1.0 * m)
      for (int side = 0; side < 2; ++side) {
        const double r0 = row + side * (stall_l + aisle);
        for (double s = 1.5 * m; s + stall_w < len - 1.5 * m; s += stall_w) {
          const Vec2 base = q[0] + s * u + r0 * v;
          if (!inner.contains(base) || !inner.contains(base + stall_l * v + stall_w * u)) continue;
          addSurface(segmentQuad(base, base + stall_l * v, 0.06 * m), Material::kMarking, kMarkingColour, 1);
          if (rng.uniform01() < 0.65) {
            Building car;
            car.car = true;
            car.parts.push_back(rect(base + (0.5 * stall_w) * u + (0.5 * stall_l) * v, v, 2.2 * m, 0.9 * m));
            car.height_m = rng.uniform(1.4, 1.7);
            car.roof = jitter(kCarPalette[rng.uniformInt(6)], rng, 0.1f);
            car.wall = car.roof;
            if (clearOfCurved(car.parts[0], 0.5)) buildings.push_back(std::move(car));
          }
        }
      }
  }

  void plaza(const ConvexPolygon& inner, const std::array<Vec2, 4>& q) {
    const double spacing = 8.0;
    const double h = rng.uniform(6, 10), r = rng.uniform(2, 3);
    const double lu = norm(q[1] - q[0]) / m, lv = norm(q[3] - q[0]) / m;
    for (double s = 4; s < lu - 4; s += spacing)
      for (double t = 4; t < lv - 4; t += spacing) {
        Tree tr;
        tr.centre = q[0] + (s / lu) * (q[1] - q[0]) + (t / lv) * (q[3] - q[0]);
        tr.radius_m = r;
        tr.height_m = h;
        tr.crown_base_m = 0.4 * h;
        tr.colour = {66, 112, 54};
        const ConvexPolygon disc = ngon(tr.centre, r * m, r * m, 8);
        bool ok = true;
        for (const Vec2& p : disc.pts) ok = ok && inner.contains(p);
        if (ok && clearOfCurved(disc, 0)) trees.push_back(tr);
      }
  }
};

}  // namespace

const char* materialName(Material m) {
  switch (m) {
    case Material::kGround:
      return "ground";
    case Material::kGrass:
      return "grass";
    case Material::kCourtyard:
      return "courtyard";
    case Material::kParking:
      return "parking";
    case Material::kWater:
      return "water";
    case Material::kPavement:
      return "pavement";
    case Material::kRoad:
      return "road";
    case Material::kMarking:
      return "marking";
    case Material::kRoof:
      return "roof";
    case Material::kCar:
      return "car";
    case Material::kTree:
      return "tree";
  }
  return "?";
}

void ConvexPolygon::finish() {
  double area2 = 0;
  for (std::size_t i = 0; i < pts.size(); ++i) area2 += cross(pts[i], pts[(i + 1) % pts.size()]);
  if (area2 < 0) std::reverse(pts.begin(), pts.end());
  lo = hi = pts.empty() ? Vec2{} : pts[0];
  for (const Vec2& p : pts) {
    lo = {std::min(lo.x, p.x), std::min(lo.y, p.y)};
    hi = {std::max(hi.x, p.x), std::max(hi.y, p.y)};
  }
}

bool ConvexPolygon::contains(Vec2 p) const {
  if (p.x < lo.x || p.x > hi.x || p.y < lo.y || p.y > hi.y) return false;
  const std::size_t n = pts.size();
  for (std::size_t i = 0; i < n; ++i)
    if (cross(pts[(i + 1) % n] - pts[i], p - pts[i]) < 0) return false;
  return true;
}

void WorldOptions::check() const {
  if (!(width_m >= 50 && height_m >= 50 && width_m <= 20000 && height_m <= 20000))
    throw Error("synth", "world size must be within 50 m .. 20 km on each side");
  if (!(block_min_m >= 40 && block_max_m >= block_min_m))
    throw Error("synth", "road grid spacing must be >= 40 m and max >= min");
  if (!(building_fraction >= 0 && building_fraction <= 1)) throw Error("synth", "building fraction must be in [0, 1]");
  geo::mercatorFromWgs84(anchor);  // throws beyond the Web Mercator limits
}

Vec2 wpxFromWgs84(geo::LatLon p) {
  return geo::globalPixelFromWgs84(p, kWorldZoom, 1.0);
}
geo::LatLon wgs84FromWpx(Vec2 p) {
  return geo::wgs84FromGlobalPixel(p, kWorldZoom, 1.0);
}

World World::generate(const WorldOptions& o) {
  o.check();
  World w;
  w.anchor_ = o.anchor;
  w.seed_ = o.seed;
  w.metres_per_wpx_ = geo::groundResolution(o.anchor.lat_deg, kWorldZoom, 1.0);
  const double m = 1.0 / w.metres_per_wpx_;
  const Vec2 c = wpxFromWgs84(o.anchor);
  w.lo_ = {std::floor(c.x - 0.5 * o.width_m * m), std::floor(c.y - 0.5 * o.height_m * m)};
  w.hi_ = {std::ceil(c.x + 0.5 * o.width_m * m), std::ceil(c.y + 0.5 * o.height_m * m)};
  Generator g(o, m);
  g.lo = w.lo_;
  g.hi = w.hi_;
  g.grid();
  w.surfaces_ = std::move(g.surfaces);
  w.buildings_ = std::move(g.buildings);
  w.trees_ = std::move(g.trees);
  w.nodes_ = std::move(g.nodes);
  w.edges_ = std::move(g.edges);
  w.buildIndex();
  return w;
}

World::World(geo::LatLon anchor, Vec2 lo, Vec2 hi, std::vector<Surface> surfaces, std::vector<Building> buildings,
             std::vector<Tree> trees)
    : anchor_(anchor),
      lo_(lo),
      hi_(hi),
      metres_per_wpx_(geo::groundResolution(anchor.lat_deg, kWorldZoom, 1.0)),
      surfaces_(std::move(surfaces)),
      buildings_(std::move(buildings)),
      trees_(std::move(trees)) {
  for (auto& s : surfaces_) s.poly.finish();
  for (auto& b : buildings_)
    for (auto& p : b.parts) p.finish();
  buildIndex();
}

void World::buildIndex() {
  // Centroids of buildings.
  for (auto& b : buildings_) {
    double area = 0;
    Vec2 acc{0, 0};
    for (const auto& part : b.parts) {
      const std::size_t n = part.pts.size();
      for (std::size_t i = 1; i + 1 < n; ++i) {
        const double a = 0.5 * cross(part.pts[i] - part.pts[0], part.pts[i + 1] - part.pts[0]);
        acc = acc + (a / 3.0) * (part.pts[0] + part.pts[i] + part.pts[i + 1]);
        area += a;
      }
    }
    b.centroid = area > 0 ? (1.0 / area) * acc : b.parts.at(0).pts.at(0);
  }
  // Index extends a little beyond the bounds (roads run past the edges).
  const double pad = 256;
  const Vec2 ilo{lo_.x - pad, lo_.y - pad};
  cols_ = static_cast<int>(std::ceil((hi_.x - lo_.x + 2 * pad) / kCellWpx));
  rows_ = static_cast<int>(std::ceil((hi_.y - lo_.y + 2 * pad) / kCellWpx));
  cells_.assign(static_cast<std::size_t>(cols_) * rows_, Cell{});
  const auto each = [&](Vec2 a, Vec2 b, auto&& fn) {
    const int c0 = std::max(0, static_cast<int>(std::floor((a.x - ilo.x) / kCellWpx)));
    const int r0 = std::max(0, static_cast<int>(std::floor((a.y - ilo.y) / kCellWpx)));
    const int c1 = std::min(cols_ - 1, static_cast<int>(std::floor((b.x - ilo.x) / kCellWpx)));
    const int r1 = std::min(rows_ - 1, static_cast<int>(std::floor((b.y - ilo.y) / kCellWpx)));
    for (int r = r0; r <= r1; ++r)
      for (int c = c0; c <= c1; ++c) fn(cells_[static_cast<std::size_t>(r) * cols_ + c]);
  };
  for (std::size_t i = 0; i < surfaces_.size(); ++i)
    each(surfaces_[i].poly.lo, surfaces_[i].poly.hi, [&](Cell& c) { c.surfaces.push_back(static_cast<int>(i)); });
  for (std::size_t i = 0; i < buildings_.size(); ++i)
    for (const auto& p : buildings_[i].parts)
      each(p.lo, p.hi, [&](Cell& c) {
        if (c.buildings.empty() || c.buildings.back() != static_cast<int>(i))
          c.buildings.push_back(static_cast<int>(i));
      });
  const double m = 1.0 / metres_per_wpx_;
  for (std::size_t i = 0; i < trees_.size(); ++i) {
    const double r = trees_[i].radius_m * m;
    each(trees_[i].centre - Vec2{r, r}, trees_[i].centre + Vec2{r, r},
         [&](Cell& c) { c.trees.push_back(static_cast<int>(i)); });
  }
  for (Cell& c : cells_)
    std::sort(c.surfaces.begin(), c.surfaces.end(), [&](int a, int b) {
      if (surfaces_[a].layer != surfaces_[b].layer) return surfaces_[a].layer > surfaces_[b].layer;
      return a > b;
    });
}

const World::Cell* World::cellAt(Vec2 p) const {
  const double pad = 256;
  const int c = static_cast<int>(std::floor((p.x - (lo_.x - pad)) / kCellWpx));
  const int r = static_cast<int>(std::floor((p.y - (lo_.y - pad)) / kCellWpx));
  if (c < 0 || r < 0 || c >= cols_ || r >= rows_) return nullptr;
  return &cells_[static_cast<std::size_t>(r) * cols_ + c];
}

Rgb World::groundAt(Vec2 p) const {
  const Cell* cell = cellAt(p);
  if (cell)
    for (int i : cell->surfaces)
      if (surfaces_[i].poly.contains(p)) return surfaces_[i].colour;
  return kGroundColour;
}

TopSample World::topAt(Vec2 p) const {
  TopSample out;
  const Cell* cell = cellAt(p);
  if (!cell) {
    out.colour = kGroundColour;
    return out;
  }
  for (int b : cell->buildings) {
    const Building& bd = buildings_[b];
    if (bd.height_m <= out.height_m) continue;
    for (const auto& part : bd.parts)
      if (part.contains(p)) {
        out.height_m = bd.height_m;
        out.colour = bd.roof;
        out.material = bd.car ? Material::kCar : Material::kRoof;
        out.building = b;
        break;
      }
  }
  const double m = 1.0 / metres_per_wpx_;
  for (int t : cell->trees) {
    const Tree& tr = trees_[t];
    const double dx = p.x - tr.centre.x, dy = p.y - tr.centre.y, r = tr.radius_m * m;
    if (dx * dx + dy * dy <= r * r && tr.height_m > out.height_m) {
      out.height_m = tr.height_m;
      // Rounded canopy: darker towards the rim.
      const float k = static_cast<float>(1.05 - 0.35 * (dx * dx + dy * dy) / (r * r));
      out.colour = {tr.colour.r * k, tr.colour.g * k, tr.colour.b * k};
      out.material = Material::kTree;
      out.tree = t;
      out.building = -1;
    }
  }
  if (out.building >= 0 || out.tree >= 0) return out;
  for (int i : cell->surfaces)
    if (surfaces_[i].poly.contains(p)) {
      out.colour = surfaces_[i].colour;
      out.material = surfaces_[i].material;
      return out;
    }
  out.colour = kGroundColour;
  return out;
}

int World::spansAt(Vec2 p, Span* out, int max_spans) const {
  const Cell* cell = cellAt(p);
  if (!cell) return 0;
  int n = 0;
  for (int b : cell->buildings) {
    if (n >= max_spans) break;
    const Building& bd = buildings_[b];
    for (const auto& part : bd.parts)
      if (part.contains(p)) {
        out[n++] = {0.f, static_cast<float>(bd.height_m), bd.wall, bd.roof, b};
        break;
      }
  }
  const double m = 1.0 / metres_per_wpx_;
  for (int t : cell->trees) {
    if (n >= max_spans) break;
    const Tree& tr = trees_[t];
    const double rho = std::hypot(p.x - tr.centre.x, p.y - tr.centre.y) / m;
    if (rho >= tr.radius_m) continue;
    const double hc = 0.5 * (tr.crown_base_m + tr.height_m), a = 0.5 * (tr.height_m - tr.crown_base_m);
    const double dz = a * std::sqrt(1.0 - (rho / tr.radius_m) * (rho / tr.radius_m));
    const float shade = static_cast<float>(0.75 + 0.25 * (1.0 - rho / tr.radius_m));
    const Rgb c{tr.colour.r * shade, tr.colour.g * shade, tr.colour.b * shade};
    out[n++] = {static_cast<float>(hc - dz), static_cast<float>(hc + dz), c, tr.colour, -1};
    if (rho < 0.25 && n < max_spans) out[n++] = {0.f, static_cast<float>(hc), kTrunk, kTrunk, -1};
  }
  return n;
}

nlohmann::json World::toJson() const {
  using nlohmann::json;
  const auto ll = [](Vec2 p) {
    const geo::LatLon q = wgs84FromWpx(p);
    return json::array({q.lat_deg, q.lon_deg});
  };
  const auto rgb = [](Rgb c) { return json::array({std::lround(c.r), std::lround(c.g), std::lround(c.b)}); };
  json j;
  j["anchor"] = {{"lat", anchor_.lat_deg}, {"lon", anchor_.lon_deg}};
  j["seed"] = seed_;
  j["frame"] = "Web Mercator zoom-20 global pixels (x east, y south); EPSG:3857 metres = wpx * res - pi*R";
  j["crs"] = "EPSG:3857";
  j["zoom"] = kWorldZoom;
  j["mercator_metres_per_wpx"] = geo::mercatorMetresPerPixel(kWorldZoom, 1.0);
  j["ground_metres_per_wpx"] = metres_per_wpx_;
  j["bounds_wpx"] = {lo_.x, lo_.y, hi_.x, hi_.y};
  j["bounds_latlon"] = {ll(lo_), ll(hi_)};
  json bs = json::array();
  for (const auto& b : buildings_) {
    json parts = json::array();
    for (const auto& p : b.parts) {
      json pts = json::array();
      for (const Vec2& q : p.pts) pts.push_back({q.x, q.y});
      parts.push_back(pts);
    }
    bs.push_back({{"centroid_wpx", {b.centroid.x, b.centroid.y}},
                  {"centroid_latlon", ll(b.centroid)},
                  {"height_m", b.height_m},
                  {"roof_rgb", rgb(b.roof)},
                  {"wall_rgb", rgb(b.wall)},
                  {"car", b.car},
                  {"parts_wpx", parts}});
  }
  j["buildings"] = bs;
  json ts = json::array();
  for (const auto& t : trees_)
    ts.push_back({{"centre_wpx", {t.centre.x, t.centre.y}},
                  {"radius_m", t.radius_m},
                  {"height_m", t.height_m},
                  {"crown_base_m", t.crown_base_m}});
  j["trees"] = ts;
  json nodes = json::array();
  for (const auto& n : nodes_) nodes.push_back({n.p.x, n.p.y});
  j["road_nodes_wpx"] = nodes;
  json edges = json::array();
  for (const auto& e : edges_) edges.push_back({{"a", e.a}, {"b", e.b}, {"width_m", e.width_m}, {"lanes", e.lanes}});
  j["road_edges"] = edges;
  j["counts"] = {{"surfaces", surfaces_.size()}, {"buildings", buildings_.size()}, {"trees", trees_.size()}};
  return j;
}

}  // namespace cvml::synth
