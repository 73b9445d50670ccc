#pragma once
// A procedural 2.5-D city with known truth, behind cvml-synth.
//
// WORLD FRAME ("wpx"): Web Mercator global pixel coordinates at zoom 20, scale 1 (see
// cvml/geo/web_mercator.hpp): x to the east, y to the SOUTH, 1 unit = 2*pi*R / 2^28 Web Mercator
// metres (0.149 m), i.e. about 0.0924 ground metres at Oxford. Because Web Mercator is conformal
// and north-up, directions in wpx are true directions: north is -y, a compass bearing b (0 = north,
// clockwise) is the wpx direction (sin b, -cos b). Ground distances use metresPerWpx(), the ground
// resolution at the anchor's latitude (the scale changes by < 0.05 % over a 2 km world).
// Heights are true metres above the (flat) ground.
//
// Everything is deterministic from WorldOptions (and its seed): the same options give the same
// world on every machine (cvml's Pcg32; no std:: distributions).

#include <array>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cvml/geo/web_mercator.hpp"

namespace cvml::synth {

using geo::Vec2;

struct Rgb {
  float r = 0, g = 0, b = 0;  // 0..255
};

enum class Material : std::uint8_t {
  kGround,
  kGrass,
  kCourtyard,
  kParking,
  kWater,
  kPavement,
  kRoad,
  kMarking,
  kRoof,
  kCar,
  kTree
};
const char* materialName(Material m);

// A convex polygon in wpx (vertices in order, either orientation).
struct ConvexPolygon {
  std::vector<Vec2> pts;
  Vec2 lo, hi;    // bounding box
  void finish();  // computes the bounding box and normalises to counter-clockwise (in x-right, y-down)
  bool contains(Vec2 p) const;
};

struct Surface {  // flat ground-level area (drawn in layer order, higher layers on top)
  ConvexPolygon poly;
  Material material = Material::kGround;
  Rgb colour;
  int layer = 0;
};

struct Building {  // a prism: union of convex parts, flat roof
  std::vector<ConvexPolygon> parts;
  double height_m = 10.0;
  Rgb roof, wall;
  bool car = false;  // parked cars are small buildings
  Vec2 centroid;     // wpx, area-weighted over the parts
};

struct Tree {
  Vec2 centre;                // wpx
  double radius_m = 3.0;      // canopy radius
  double height_m = 8.0;      // canopy top
  double crown_base_m = 3.0;  // canopy bottom (trunk below)
  Rgb colour;
};

struct RoadNode {
  Vec2 p;  // wpx
};
struct RoadEdge {
  int a = 0, b = 0;      // node indices
  double width_m = 7.0;  // carriageway width
  int lanes = 2;
};

struct WorldOptions {
  geo::LatLon anchor{51.7566, -1.2599};  // world centre (default: Oxford city centre)
  double width_m = 400.0;                // east-west extent, ground metres
  double height_m = 400.0;               // north-south extent
  std::uint64_t seed = 1;
  double block_min_m = 70.0, block_max_m = 115.0;  // road grid spacing
  double building_fraction = 0.6;                  // share of blocks with buildings
  bool curved_roads = true;
  void check() const;  // throws cvml::Error("synth", ...)
};

// What lies at a point, seen from above.
struct TopSample {
  Rgb colour;
  double height_m = 0.0;  // 0 for ground surfaces
  Material material = Material::kGround;
  int building = -1;  // index into buildings(), or -1
  int tree = -1;      // index into trees(), or -1
};

// A vertical run of solid matter at a point (ground renderer).
struct Span {
  float bottom_m = 0, top_m = 0;
  Rgb side;  // seen from the side
  Rgb top;   // seen from above
  int building = -1;
};

class World {
 public:
  static World generate(const WorldOptions& options);
  // A world from explicit objects (tests). Bounds in wpx.
  World(geo::LatLon anchor, Vec2 lo, Vec2 hi, std::vector<Surface> surfaces, std::vector<Building> buildings,
        std::vector<Tree> trees);

  const geo::LatLon& anchor() const { return anchor_; }
  Vec2 lo() const { return lo_; }  // bounds, wpx (north-west corner)
  Vec2 hi() const { return hi_; }  // south-east corner
  double metresPerWpx() const { return metres_per_wpx_; }
  std::uint64_t seed() const { return seed_; }

  const std::vector<Surface>& surfaces() const { return surfaces_; }
  const std::vector<Building>& buildings() const { return buildings_; }
  const std::vector<Tree>& trees() const { return trees_; }
  const std::vector<RoadNode>& roadNodes() const { return nodes_; }
  const std::vector<RoadEdge>& roadEdges() const { return edges_; }

  TopSample topAt(Vec2 p) const;
  // Up to 4 spans at p, bottom-up order not guaranteed; returns the count. The ground itself is
  // not a span (use topAt for its colour).
  int spansAt(Vec2 p, Span* out, int max_spans) const;
  // The colour of the ground-level surface at p (ignoring buildings and trees).
  Rgb groundAt(Vec2 p) const;

  // The truth as JSON: anchor, CRS, resolution, bounds, objects.
  nlohmann::json toJson() const;

  // Grid index: objects whose bounding box meets a cell. Public for the shadow map.
  struct Cell {
    std::vector<int> surfaces;  // sorted by (layer desc, index desc): first hit wins
    std::vector<int> buildings;
    std::vector<int> trees;
  };
  const Cell* cellAt(Vec2 p) const;
  static constexpr double kCellWpx = 128.0;

 private:
  World() = default;
  void buildIndex();

  geo::LatLon anchor_;
  Vec2 lo_, hi_;
  double metres_per_wpx_ = 0.0924;
  std::uint64_t seed_ = 0;
  std::vector<Surface> surfaces_;
  std::vector<Building> buildings_;
  std::vector<Tree> trees_;
  std::vector<RoadNode> nodes_;
  std::vector<RoadEdge> edges_;
  int cols_ = 0, rows_ = 0;
  std::vector<Cell> cells_;
};

// World pixel of a WGS84 point and back (zoom-20 global pixels).
Vec2 wpxFromWgs84(geo::LatLon p);
geo::LatLon wgs84FromWpx(Vec2 p);
inline constexpr int kWorldZoom = 20;

}  // namespace cvml::synth
