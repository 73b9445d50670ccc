// cvml-stitch: the tiles and their georeference (embedded, world file, --index, --pattern).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <optional>
#include <regex>
#include <set>

#include "cvml/common/csv.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"
#include "cvml/common/text.hpp"
#include "cvml/geo/crs.hpp"
#include "cvml/geo/gdal_support.hpp"
#include "cvml/geo/stitch.hpp"
#include "cvml/geo/web_mercator.hpp"
#include "stitch_internal.hpp"
#include "tile_warp.hpp"

namespace fs = std::filesystem;

namespace cvml::geo {

using detail::Opened;

namespace {

bool isImage(const fs::path& p) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), ::tolower);
  return e == ".png" || e == ".jpg" || e == ".jpeg" || e == ".tif" || e == ".tiff";
}

// The frame of --index rows whose crs is "local": positions without a CRS (see --gcp).
constexpr const char* kLocalFrameWkt =
    "LOCAL_CS[\"cvml-stitch local frame\",UNIT[\"metre\",1],AXIS[\"Easting\",EAST],AXIS[\"Northing\",NORTH]]";

// One --index row. Recognised layouts (header names; `file` always):
//   crs,gt0..gt5                    the geotransform (GDAL order), as cvml-synth's truth.csv;
//   crs,cx,cy,resolution            north-up, centre (cx, cy) in crs, square pixels;
//   crs,x0,y0,resolution            north-up, top-left corner (x0, y0) in crs;
//   lat,lon,zoom[,scale]            a Static-Maps image centred on (lat, lon) (EPSG:3857).
// crs "local": positions in a frame without CRS (see --gcp). The image size comes from the file.
struct IndexRow {
  enum Kind { kGeoTransform, kCentre, kCorner, kStaticMap } kind = kGeoTransform;
  std::string crs;
  std::array<double, 6> gt{};
  double x = 0, y = 0, resolution = 0;  // kCentre / kCorner; kStaticMap: x = lon, y = lat
  int zoom = 0, scale = 1;
  std::array<double, 6> geoTransform(int w, int h) const {
    switch (kind) {
      case kCentre:
        return {x - 0.5 * w * resolution, resolution, 0, y + 0.5 * h * resolution, 0, -resolution};
      case kCorner:
        return {x, resolution, 0, y, 0, -resolution};
      case kStaticMap:
        return staticMapGeoTransform({y, x}, zoom, w / scale, h / scale, scale).toGdal();
      default:
        return gt;
    }
  }
};

std::map<std::string, IndexRow> readIndex(const fs::path& p) {
  const CsvTable t = CsvTable::read(p, "stitch");
  const auto has = [&](std::initializer_list<const char*> names) {
    return std::all_of(names.begin(), names.end(), [&](const char* n) { return t.has(n); });
  };
  IndexRow::Kind kind;
  if (has({"file", "crs", "gt0", "gt1", "gt2", "gt3", "gt4", "gt5"}))
    kind = IndexRow::kGeoTransform;
  else if (has({"file", "crs", "cx", "cy", "resolution"}))
    kind = IndexRow::kCentre;
  else if (has({"file", "crs", "x0", "y0", "resolution"}))
    kind = IndexRow::kCorner;
  else if (has({"file", "lat", "lon", "zoom"}))
    kind = IndexRow::kStaticMap;
  else
    throw Error("stitch", where(p, 1) +
                              ": index header needs file and one of: crs,gt0..gt5 | crs,cx,cy,resolution | "
                              "crs,x0,y0,resolution | lat,lon,zoom[,scale]");
  std::map<std::string, IndexRow> out;
  for (std::size_t row = 0; row < t.rows(); ++row) {
    const std::string at = t.where(row);
    const auto num = [&](const std::string& k) { return t.number(row, k); };
    IndexRow r;
    r.kind = kind;
    if (t.has("crs")) r.crs = t.text(row, "crs");
    switch (kind) {
      case IndexRow::kGeoTransform:
        for (int k = 0; k < 6; ++k) r.gt[k] = num("gt" + std::to_string(k));
        break;
      case IndexRow::kCentre:
      case IndexRow::kCorner:
        r.x = num(kind == IndexRow::kCentre ? "cx" : "x0");
        r.y = num(kind == IndexRow::kCentre ? "cy" : "y0");
        r.resolution = num("resolution");
        if (!(r.resolution > 0)) throw Error("stitch", at + ": resolution must be positive");
        break;
      case IndexRow::kStaticMap: {
        r.crs = "EPSG:3857";
        r.y = num("lat");
        r.x = num("lon");
        const double z = num("zoom"), sc = t.has("scale") ? num("scale") : 1.0;
        if (z != std::floor(z) || z < 0 || z > 30) throw Error("stitch", at + ": zoom must be an integer in [0, 30]");
        if (sc != 1 && sc != 2) throw Error("stitch", at + ": scale must be 1 or 2");
        if (!(std::abs(r.y) < kMaxLatitudeDeg)) throw Error("stitch", at + ": lat outside Web Mercator's range");
        r.zoom = static_cast<int>(z);
        r.scale = static_cast<int>(sc);
        break;
      }
    }
    out[t.text(row, "file")] = r;
  }
  return out;
}

// --pattern: a preset or a template of the tile's name (or, when it holds a '/', of the end of its
// path below the input folder) with numeric fields {e} {n} (centre in --src-crs), {x0} {y0} (top-left
// corner in --src-crs), {lat} {lon} (Static-Maps centre), {z} {x} {y} (slippy-map tile) and {*}
// (anything). Presets: utm-en = {e}_{n}.{*}, static = satellite_{lat}_{lon}.{*}, xyz = {z}/{x}/{y}.{*}.
class NamePattern {
 public:
  explicit NamePattern(const std::string& spec) : text_(spec) {
    const std::string t = spec == "utm-en"   ? "{e}_{n}.{*}"
                          : spec == "static" ? "satellite_{lat}_{lon}.{*}"
                          : spec == "xyz"    ? "{z}/{x}/{y}.{*}"
                                             : spec;
    if (t.find('{') == std::string::npos)
      throw Error("stitch", "--pattern " + spec + ": not a preset (utm-en, static, xyz) and no {field} in it");
    path_ = t.find('/') != std::string::npos;
    std::string re = path_ ? "(?:.*/)?" : "";
    static const std::string kNumber = "([-+]?(?:[0-9]+\\.?[0-9]*|\\.[0-9]+)(?:[eE][-+]?[0-9]+)?)";
    for (std::size_t i = 0; i < t.size();) {
      if (t[i] == '{') {
        const std::size_t close = t.find('}', i);
        if (close == std::string::npos) throw Error("stitch", "--pattern " + spec + ": '{' without '}'");
        const std::string field = t.substr(i + 1, close - i - 1);
        static const std::set<std::string> kFields = {"e", "n", "x0", "y0", "lat", "lon", "z", "x", "y"};
        if (field == "*") {
          re += path_ ? "[^/]*" : ".*";
        } else if (kFields.count(field)) {
          if (std::find(fields_.begin(), fields_.end(), field) != fields_.end())
            throw Error("stitch", "--pattern " + spec + ": {" + field + "} twice");
          fields_.push_back(field);
          re += kNumber;
        } else {
          throw Error("stitch", "--pattern " + spec + ": unknown field {" + field + "} (e n x0 y0 lat lon z x y *)");
        }
        i = close + 1;
      } else {
        if (std::strchr(".^$|()[]*+?}\\", t[i])) re += '\\';
        re += t[i++];
      }
    }
    const auto has = [&](const char* k) { return std::find(fields_.begin(), fields_.end(), k) != fields_.end(); };
    const int sets =
        (has("e") && has("n")) + (has("x0") && has("y0")) + (has("lat") && has("lon")) + (has("x") && has("y"));
    const std::size_t expected = has("e") || has("x0") || has("lat") ? 2 : has("z") ? 3 : 2;
    if (sets != 1 || fields_.size() != expected)
      throw Error("stitch", "--pattern " + spec +
                                ": needs exactly one of {e}{n}, {x0}{y0}, {lat}{lon}, {x}{y} (with optional {z})");
    re_ = std::regex(re);
  }
  std::optional<std::map<std::string, double>> match(const std::string& rel) const {
    const std::string subject = path_ ? rel : fs::path(rel).filename().string();
    std::smatch m;
    if (!std::regex_match(subject, m, re_)) return std::nullopt;
    std::map<std::string, double> out;
    for (std::size_t k = 0; k < fields_.size(); ++k) {
      double v;
      if (!tryParseDouble(m[k + 1].str(), v)) return std::nullopt;
      out[fields_[k]] = v;
    }
    return out;
  }
  const std::string& text() const { return text_; }

 private:
  std::string text_;
  bool path_ = false;
  std::vector<std::string> fields_;
  std::regex re_;
};

// "13733 MB": --max-memory's unit (2^20 bytes).
std::string megabytes(double bytes) {
  char b[32];
  std::snprintf(b, sizeof b, "%.0f MB", bytes / (1024.0 * 1024.0));
  return b;
}

}  // namespace

void StitchOptions::check() const {
  if (!fs::is_directory(input)) throw Error("stitch", "input " + input.string() + ": not a folder");
  if (output.empty()) throw Error("stitch", "-o/--output is required");
  enumName(kBlendModeNames, blend);  // a value outside the enum (a cast int) is refused
  if (!pattern.empty()) NamePattern check_pattern(pattern);
  if (crop_top < 0 || crop_bottom < 0 || crop_left < 0 || crop_right < 0)
    throw Error("stitch", "crops must be >= 0 px");
  if (scale != 1 && scale != 2) throw Error("stitch", "--scale must be 1 or 2");
  if (!(prior_px > 0)) throw Error("stitch", "--prior must be positive");
  if (threads < 1) throw Error("stitch", "threads must be >= 1");
  if (!(max_pixels >= 1)) throw Error("stitch", "--max-pixels must be >= 1");
  if (max_memory < (std::size_t{1} << 20)) throw Error("stitch", "--max-memory must be at least 1 MB");
  if (tr && !((*tr)[0] > 0 && (*tr)[1] > 0 && std::isfinite((*tr)[0]) && std::isfinite((*tr)[1])))
    throw Error("stitch", "--tr must be positive pixel sizes");
  if (bbox && !((*bbox)[0] < (*bbox)[2] && (*bbox)[1] < (*bbox)[3]))
    throw Error("stitch", "--bbox must be xmin ymin xmax ymax with xmin < xmax and ymin < ymax");
  if (!resample.empty()) detail::resampleAlgorithm(resample);
  if (!(warp_error_px >= 0)) throw Error("stitch", "--warp-error must be >= 0 px");
  for (const auto& [flag, file] : {std::pair<const char*, const fs::path*>{"--gcp", &gcp}, {"--index", &index}})
    if (!file->empty() && !fs::is_regular_file(*file))
      throw Error("stitch", std::string(flag) + " " + file->string() + ": no such file");
}

// The world file GDAL would read beside an image (".pgw" / ".pngw" / ".wld", any case), or "".
fs::path worldFileOf(const fs::path& image) {
  std::string ext = image.extension().string();
  if (ext.size() < 2) return {};
  ext = ext.substr(1);
  const std::string short_ext = std::string(1, ext.front()) + ext.back() + "w";
  for (const std::string& e : {short_ext, ext + "w", std::string("wld")})
    for (const bool upper : {false, true}) {
      std::string x = e;
      if (upper)
        for (char& ch : x) ch = static_cast<char>(std::toupper(static_cast<unsigned char>(ch)));
      fs::path p = image;
      p.replace_extension("." + x);
      if (fs::is_regular_file(p)) return p;
    }
  return {};
}

// A world file read strictly (GDAL reads a word as 0 and goes on): six lines, each one finite
// number (A, D, B, E, C, F), pixel sizes A and E not zero. Throws naming file:line.
void checkWorldFile(const fs::path& wf) {
  const auto lines = readLines(wf, "stitch");
  std::vector<double> v;
  for (std::size_t i = 0; i < lines.size(); ++i) {
    const auto t = trim(lines[i]);
    if (t.empty()) continue;
    double x = 0;
    if (!tryParseDouble(t, x))
      throw Error("stitch", where(wf, i + 1) + ": '" + std::string(t) + "' is not a number (a world file has six)");
    if (!std::isfinite(x))
      throw Error("stitch", where(wf, i + 1) + ": '" + std::string(t) + "' is not a finite number");
    v.push_back(x);
  }
  if (v.size() != 6)
    throw Error("stitch",
                wf.string() + ": " + std::to_string(v.size()) + " values; a world file has six (A D B E C F)");
  if (v[0] == 0 || v[3] == 0) throw Error("stitch", wf.string() + ": a pixel size (line 1 or 4) is zero");
}

// The tile's samples as the mosaic will read them: data type (complex types refused), bands with
// nodata (--src-nodata replaces the file's; a value no sample of the type can hold -- a Byte band
// with nodata -1 -- is dropped with a warning, as it can never match), colours, descriptions,
// palette and alpha band.
namespace {
RasterFormat tileFormat(GDALDataset& ds, const std::string& name, const StitchOptions& o,
                        std::set<std::string>& warned) {
  RasterFormat f;
  const int nb = ds.GetRasterCount();
  if (nb < 1) throw Error("stitch", "tile " + name + ": no raster bands");
  const GDALDataType type = ds.GetRasterBand(1)->GetRasterDataType();
  f.type = static_cast<int>(type);
  if (GDALDataTypeIsComplex(type) || type == GDT_Unknown)
    throw Error("stitch", "tile " + name + ": " + f.typeName() + " samples are not imagery (complex or unknown type)");
  if (!o.src_nodata.empty() && o.src_nodata.size() != 1 && static_cast<int>(o.src_nodata.size()) != nb)
    throw Error("stitch", "--src-nodata gives " + std::to_string(o.src_nodata.size()) + " values; tile " + name +
                              " has " + std::to_string(nb) + " bands (give one value, or one per band)");
  f.bands.resize(nb);
  for (int b = 1; b <= nb; ++b) {
    GDALRasterBand* band = ds.GetRasterBand(b);
    if (band->GetRasterDataType() != type)
      throw Error("stitch", "tile " + name + ": band " + std::to_string(b) + " is " +
                                GDALGetDataTypeName(band->GetRasterDataType()) + ", band 1 " + f.typeName() +
                                " (bands of one data type are needed)");
    BandFormat& bf = f.bands[b - 1];
    bf.colour = band->GetColorInterpretation();
    if (const char* d = band->GetDescription(); d && *d) bf.description = d;
    if (bf.colour == GCI_AlphaBand) f.alpha_band = b;
    int has = 0;
    const double nd = band->GetNoDataValue(&has);
    std::optional<double> value;
    if (!o.src_nodata.empty())
      value = o.src_nodata[o.src_nodata.size() == 1 ? 0 : b - 1];
    else if (has)
      value = nd;
    if (value && !detail::representable(*value, type)) {
      // Once per band and value: a folder of such tiles would repeat it for each.
      if (warned.insert(std::to_string(b) + " " + formatDouble(*value)).second)
        log::warn(
            "stitch: tile {}: band {} nodata {} is not a {} value, so no sample can be nodata: ignored (here and in "
            "the other tiles)",
            name, b, formatDouble(*value), f.typeName());
      value.reset();
    }
    if (f.alpha_band != b) bf.nodata = value;
  }
  if (const GDALColorTable* ct = ds.GetRasterBand(1)->GetColorTable()) {
    for (int i = 0; i < ct->GetColorEntryCount(); ++i) {
      const GDALColorEntry* e = ct->GetColorEntry(i);
      f.palette.push_back({e->c1, e->c2, e->c3, e->c4});
    }
  }
  return f;
}
}  // namespace

std::vector<StitchTile> discoverTiles(const StitchOptions& o, std::vector<std::string>* skipped) {
  initGdal();
  std::vector<fs::path> files;
  if (o.recursive) {
    for (auto& e : fs::recursive_directory_iterator(o.input))
      if (e.is_regular_file() && isImage(e.path())) files.push_back(e.path());
  } else {
    for (auto& e : fs::directory_iterator(o.input))
      if (e.is_regular_file() && isImage(e.path())) files.push_back(e.path());
  }
  if (!o.recursive &&
      (o.pattern == "xyz" || o.pattern.find('/') != std::string::npos))  // z/x/y.png lives in sub-folders
    for (auto& e : fs::recursive_directory_iterator(o.input))
      if (e.is_regular_file() && isImage(e.path())) files.push_back(e.path());
  std::sort(files.begin(), files.end());
  files.erase(std::unique(files.begin(), files.end()), files.end());
  if (files.empty())
    throw Error("stitch", "input " + o.input.string() + ": no tiles (.png, .jpg, .tif)" +
                              (o.recursive ? "" : " (use --recursive for sub-folders)"));
  std::map<std::string, IndexRow> index;
  if (!o.index.empty()) index = readIndex(o.index);
  std::optional<NamePattern> pattern;
  if (!o.pattern.empty()) pattern.emplace(o.pattern);
  std::vector<std::shared_ptr<const Crs>> crss;  // the distinct CRSs met so far
  std::vector<StitchTile> tiles;
  std::set<std::string> nodata_warned;
  for (const fs::path& path : files) {
    StitchTile t;
    t.path = path;
    t.name = fs::relative(path, o.input).generic_string();
    Opened f;
    clearGdalError();
    f.ds = static_cast<GDALDataset*>(
        GDALOpenEx(path.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY, nullptr, nullptr, nullptr));
    if (!f.ds) {
      const std::string why = lastGdalError();
      std::error_code ec;
      const auto bytes = fs::file_size(path, ec);
      const std::string msg = "tile " + t.name + ": cannot read" +
                              (!why.empty()        ? " (" + why + ")"
                               : !ec && bytes == 0 ? ": the file is empty (0 bytes)"
                                                   : ": not a raster GDAL can read");
      if (!o.skip_bad) throw Error("stitch", msg);
      skipped->push_back(msg);
      log::warn("stitch: {} (skipped)", msg);
      continue;
    }
    if (const fs::path wf = worldFileOf(path); !wf.empty()) {
      try {
        checkWorldFile(wf);
      } catch (const Error& e) {
        if (!o.skip_bad) throw;
        skipped->push_back(e.what());
        log::warn("{} (skipped)", e.what());
        continue;
      }
    }
    const int w = f.ds->GetRasterXSize(), h = f.ds->GetRasterYSize();
    t.format = tileFormat(*f.ds, t.name, o, nodata_warned);
    {
      const int flags = f.ds->GetRasterBand(1)->GetMaskFlags();
      t.mask_band =
          !t.format.alpha_band && (flags & GMF_PER_DATASET) && !(flags & (GMF_ALL_VALID | GMF_NODATA | GMF_ALPHA));
    }
    // A tile must fit the decoded-tile cache: refuse it from its header, before any decoding.
    const double decoded = static_cast<double>(w) * h *
                           (static_cast<double>(t.format.pixelBytes()) + (t.mask_band || t.format.alpha_band ? 1 : 0));
    if (decoded > static_cast<double>(o.max_memory)) {
      const std::string msg = "tile " + t.name + ": " + std::to_string(w) + " x " + std::to_string(h) +
                              " px decode to " + megabytes(decoded) + ", more than --max-memory " +
                              megabytes(double(o.max_memory)) +
                              " (a corrupt header or a decompression bomb; or raise --max-memory)";
      if (!o.skip_bad) throw Error("stitch", msg);
      skipped->push_back(msg);
      log::warn("stitch: {} (skipped)", msg);
      continue;
    }
    std::array<double, 6> g{};
    std::unique_ptr<Crs> crs;
    const bool has_gt = f.ds->GetGeoTransform(g.data()) == CE_None &&
                        !(g[0] == 0 && g[1] == 1 && g[2] == 0 && g[3] == 0 && g[4] == 0 && g[5] == 1);
    if (has_gt) {
      t.source = "embedded";
      if (const OGRSpatialReference* srs = f.ds->GetSpatialRef()) {
        char* wkt = nullptr;
        srs->exportToWkt(&wkt);
        crs = std::make_unique<Crs>(Crs::fromWkt(wkt ? wkt : ""));
        CPLFree(wkt);
      } else {
        fs::path prj = path;
        prj.replace_extension(".prj");
        if (fs::is_regular_file(prj))
          crs = std::make_unique<Crs>(Crs::fromUserInput(prj.string()));
        else if (!o.src_crs.empty())
          crs = std::make_unique<Crs>(Crs::fromUserInput(o.src_crs));
        else
          throw Error("stitch", "tile " + t.name + ": world file but no CRS: add a .prj beside it or give --src-crs");
      }
    } else if (index.count(t.name) || index.count(path.filename().string())) {
      const IndexRow& r = index.count(t.name) ? index.at(t.name) : index.at(path.filename().string());
      g = r.geoTransform(w, h);
      crs = std::make_unique<Crs>(r.crs == "local" ? Crs::fromWkt(kLocalFrameWkt) : Crs::fromUserInput(r.crs));
      t.source = "index";
    } else if (pattern) {
      t.source = "pattern:" + o.pattern;
      const auto fields = pattern->match(t.name);
      if (!fields) throw Error("stitch", "tile " + t.name + ": name does not match --pattern " + pattern->text());
      const auto has = [&](const char* k) { return fields->count(k) > 0; };
      if (has("lat")) {  // Static-Maps image centred on (lat, lon)
        if (o.zoom < 0) throw Error("stitch", "--pattern " + pattern->text() + " needs --zoom");
        const double lat = fields->at("lat"), lon = fields->at("lon");
        if (!(std::abs(lat) < kMaxLatitudeDeg))
          throw Error("stitch", "tile " + t.name + ": latitude outside Web Mercator's range");
        g = staticMapGeoTransform({lat, lon}, o.zoom, w / o.scale, h / o.scale, o.scale).toGdal();
        crs = std::make_unique<Crs>(Crs::fromEpsg(3857));
      } else if (has("x")) {  // slippy-map tile z/x/y
        const double zf = has("z") ? fields->at("z") : o.zoom;
        if (zf < 0 || zf > 30 || zf != std::floor(zf) || fields->at("x") != std::floor(fields->at("x")) ||
            fields->at("y") != std::floor(fields->at("y")))
          throw Error("stitch", "tile " + t.name + ": z/x/y must be integers (z in 0..30, or --zoom)");
        const int z = static_cast<int>(zf);
        const double res = mercatorMetresPerPixel(z, 1.0) * 256.0 / w;
        const Vec2 tl = mercatorFromGlobalPixel({256.0 * fields->at("x"), 256.0 * fields->at("y")}, z, 1.0);
        g = {tl.x, res, 0, tl.y, 0, -res};
        crs = std::make_unique<Crs>(Crs::fromEpsg(3857));
      } else {  // a point of --src-crs: the centre (e, n) or the top-left corner (x0, y0)
        const bool centre = has("e");
        const double e = fields->at(centre ? "e" : "x0"), n = fields->at(centre ? "n" : "y0");
        if (o.src_crs.empty())
          throw Error("stitch", "--pattern " + pattern->text() + " needs --src-crs (e.g. EPSG:32630)");
        const Crs src = Crs::fromUserInput(o.src_crs);
        if (o.resolution > 0) {
          const double x0 = centre ? e - 0.5 * w * o.resolution : e, y0 = centre ? n + 0.5 * h * o.resolution : n;
          g = {x0, o.resolution, 0, y0, 0, -o.resolution};
          crs = std::make_unique<Crs>(src);
        } else if (o.zoom >= 0 && centre) {
          const Vec2 m = CrsTransform(src, Crs::fromEpsg(3857)).apply({e, n});
          const LatLon ll = wgs84FromMercator(m);
          g = staticMapGeoTransform(ll, o.zoom, w / o.scale, h / o.scale, o.scale).toGdal();
          crs = std::make_unique<Crs>(Crs::fromEpsg(3857));
        } else {
          throw Error("stitch",
                      "--pattern " + pattern->text() +
                          (centre ? " needs --zoom (Web Mercator images) or --resolution (north-up in --src-crs)"
                                  : " needs --resolution (north-up in --src-crs)"));
        }
      }
    } else {
      throw Error("stitch", "tile " + t.name +
                                ": no georeference: embed one (GeoTIFF), add a world file + .prj, "
                                "give --index FILE, or --pattern utm-en|static|xyz");
    }
    // Rotation terms (g[2], g[4]) are fine: such a tile is warped onto the north-up grid.
    if (!(std::isfinite(g[0]) && std::isfinite(g[1]) && std::isfinite(g[2]) && std::isfinite(g[3]) &&
          std::isfinite(g[4]) && std::isfinite(g[5])) ||
        g[1] * g[5] - g[2] * g[4] == 0)
      throw Error("stitch", "tile " + t.name + ": its geotransform is singular or not finite");
    for (const auto& c : crss)
      if (c->isSame(*crs)) t.crs = c;
    if (!t.crs) {
      crss.push_back(std::make_shared<const Crs>(*crs));
      t.crs = crss.back();
    }
    t.crop_x = o.crop_left;
    t.crop_y = o.crop_top;
    t.width = w - o.crop_left - o.crop_right;
    t.height = h - o.crop_top - o.crop_bottom;
    if (t.width <= 0 || t.height <= 0) throw Error("stitch", "tile " + t.name + ": cropped away entirely");
    const Affine2 full = Affine2::fromGdal(g);
    t.gt = GeoTransform(full * Affine2::translation(o.crop_left, o.crop_top));
    tiles.push_back(std::move(t));
  }
  if (tiles.empty()) throw Error("stitch", "input " + o.input.string() + ": no readable tiles");
  return tiles;
}

}  // namespace cvml::geo
