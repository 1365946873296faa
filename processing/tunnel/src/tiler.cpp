// SPDX-License-Identifier: GPL-3.0-or-later
// The chainage tiler and its merge (tiler.hpp): the untiled run's outputs in bounded memory.
#include "lithoscan/processing/tunnel/tiler.hpp"

#include <unistd.h>

#include <algorithm>
#include <bit>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <unordered_map>

#include <fmt/format.h>

#include "lithoscan/core/clock.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/formats/ply.hpp"
#include "report_parts.hpp"

namespace lithoscan::processing::tunnel {

namespace tiler_detail {

using Clock = std::chrono::steady_clock;

// A kept point as the spill files hold it.
struct Record {
  double x = 0, y = 0, z = 0;
  LocatedPoint loc;
  float intensity = 0;
  std::uint64_t id = 0;  // index among the consumed (finite) points of all inputs
};
static_assert(std::is_trivially_copyable_v<Record>);

constexpr double kBinM = 0.5;  // chainage histogram bin

// A buffered binary file of records (or bytes).
class SpillFile {
 public:
  SpillFile() = default;
  SpillFile(const SpillFile&) = delete;
  SpillFile& operator=(const SpillFile&) = delete;
  SpillFile(SpillFile&& o) noexcept : fp_(std::exchange(o.fp_, nullptr)), path_(std::move(o.path_)) {}
  ~SpillFile() { close(); }
  Result<void> open(const std::filesystem::path& p, const char* mode) {
    path_ = p;
    fp_ = std::fopen(p.c_str(), mode);
    if (!fp_) return fail(Errc::io_error, "{}: cannot open: {}", p.string(), std::strerror(errno));
    std::setvbuf(fp_, nullptr, _IOFBF, 1 << 16);
    return {};
  }
  Result<void> write(const void* data, std::size_t bytes) {
    if (std::fwrite(data, 1, bytes, fp_) != bytes) return fail(Errc::io_error, "{}: write failed: {}", path_.string(), std::strerror(errno));
    return {};
  }
  // Reads up to n records; returns how many.
  std::size_t read(Record* out, std::size_t n) { return std::fread(out, sizeof(Record), n, fp_); }
  Result<void> finish(bool sync) {
    if (!fp_) return {};
    bool ok = std::fflush(fp_) == 0;
    if (sync) ok = ok && ::fsync(fileno(fp_)) == 0;
    ok = std::fclose(fp_) == 0 && ok;
    fp_ = nullptr;
    if (!ok) return fail(Errc::io_error, "{}: write failed: {}", path_.string(), std::strerror(errno));
    return {};
  }
  void close() {
    if (fp_) std::fclose(fp_);
    fp_ = nullptr;
  }

 private:
  std::FILE* fp_ = nullptr;
  std::filesystem::path path_;
};

// deviation.ply written row by row, byte for byte what formats::write_ply writes for the untiled
// run's cloud (binary little endian; x y z; red green blue; intensity; the scalars by name:
// angle_deg, chainage_m, deviation).
class DeviationPlyWriter {
 public:
  Result<void> open(const std::filesystem::path& file, std::uint64_t n, bool dbl, bool intensity, const std::vector<std::string>& comments) {
    file_ = file;
    tmp_ = file;
    tmp_ += ".tmp";
    dbl_ = dbl;
    intensity_ = intensity;
    LITHOSCAN_TRY(out_.open(tmp_, "wb"));
    std::string h = "ply\nformat binary_little_endian 1.0\ncomment unit: m\ncomment written by lithoscan\n";
    for (const auto& c : comments) h += "comment " + c + "\n";
    const char* t = dbl ? "double" : "float";
    h += fmt::format("element vertex {}\nproperty {} x\nproperty {} y\nproperty {} z\n", n, t, t, t);
    h += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    if (intensity) h += "property float intensity\n";
    h += "property float angle_deg\nproperty float chainage_m\nproperty float deviation\nend_header\n";
    return out_.write(h.data(), h.size());
  }
  template <class T>
  void put(T v) {
    static_assert(std::endian::native == std::endian::little);
    const auto* b = reinterpret_cast<const char*>(&v);
    row_.append(b, sizeof(T));
  }
  Result<void> add(const Record& r, Rgb colour, float chainage) {
    if (dbl_) {
      put(r.x), put(r.y), put(r.z);
    } else {
      put(static_cast<float>(r.x)), put(static_cast<float>(r.y)), put(static_cast<float>(r.z));
    }
    put(colour[0]), put(colour[1]), put(colour[2]);
    if (intensity_) put(r.intensity);
    put(r.loc.angle_deg), put(chainage), put(r.loc.deviation);
    if (row_.size() >= (1 << 20)) return flush();
    return {};
  }
  Result<void> finish() {
    LITHOSCAN_TRY(flush());
    LITHOSCAN_TRY(out_.finish(true));
    std::error_code ec;
    std::filesystem::rename(tmp_, file_, ec);
    if (ec) return fail(Errc::io_error, "{}: cannot rename into place: {}", file_.string(), ec.message());
    return {};
  }

 private:
  Result<void> flush() {
    LITHOSCAN_TRY(out_.write(row_.data(), row_.size()));
    row_.clear();
    return {};
  }
  std::filesystem::path file_, tmp_;
  SpillFile out_;
  std::string row_;
  bool dbl_ = false, intensity_ = false;
};

struct PosKey {
  std::uint64_t x, y, z;
  bool operator==(const PosKey&) const = default;
};
struct PosHash {
  std::size_t operator()(const PosKey& k) const noexcept {
    std::uint64_t h = k.x * 0x9E3779B97F4A7C15ull;
    h ^= k.y + 0x7F4A7C159E3779B9ull + (h << 6) + (h >> 2);
    h ^= k.z + 0x94D049BB133111EBull + (h << 6) + (h >> 2);
    return static_cast<std::size_t>(h);
  }
};
PosKey pos_key(const Eigen::Vector3d& p) { return {std::bit_cast<std::uint64_t>(p.x()), std::bit_cast<std::uint64_t>(p.y()), std::bit_cast<std::uint64_t>(p.z())}; }

std::string mb(double bytes) { return fmt::format("{:.0f} MB", bytes / 1048576.0); }

}  // namespace tiler_detail

double tile_overlap_m(const TunnelParams& p) {
  // A voxel's points (its diagonal), a hole the optimisation fills with the alpha triangles around it,
  // the colour neighbours: 2 m beyond the largest of them.
  return std::max(p.hole_max_m, 4.0 * p.alpha_m) + 2.0 * std::sqrt(3.0) * p.voxel_m + 2.0;
}

Result<std::uint64_t> parse_memory_size(const std::string& text, const std::string& option) {
  const auto bad = [&] {
    return fail(Errc::invalid_argument, "{} {}: expected a size such as 2G, 512M or 1500000K (bytes without a suffix)", option, text);
  };
  if (text.empty()) return bad();
  std::size_t pos = 0;
  double v = 0;
  try {
    v = std::stod(text, &pos);
  } catch (...) {
    return bad();
  }
  std::string suffix = text.substr(pos);
  if (!suffix.empty() && (suffix.back() == 'B' || suffix.back() == 'b') && suffix.size() > 1) suffix.pop_back();
  if (suffix.size() > 1 && (suffix.back() == 'i')) suffix.pop_back();
  double scale = 1;
  if (suffix.empty() || suffix == "B" || suffix == "b") scale = 1;
  else if (suffix == "K" || suffix == "k") scale = 1024.0;
  else if (suffix == "M" || suffix == "m") scale = 1024.0 * 1024.0;
  else if (suffix == "G" || suffix == "g") scale = 1024.0 * 1024.0 * 1024.0;
  else if (suffix == "T" || suffix == "t") scale = 1024.0 * 1024.0 * 1024.0 * 1024.0;
  else return bad();
  if (!(v > 0) || !std::isfinite(v) || v * scale > 1.0e18) return bad();
  return static_cast<std::uint64_t>(v * scale);
}

Result<TilePlan> plan_tiles(std::span<const std::uint64_t> hist, double bin_m, double length, double overlap_m, std::uint64_t budget_bytes,
                            double fixed_length_m, const std::string& budget_text, double fixed_bytes) {
  TilePlan plan;
  plan.overlap_m = overlap_m;
  const auto nb = static_cast<std::ptrdiff_t>(hist.size());
  // Prefix sums: points in bins [i, j).
  std::vector<std::uint64_t> pre(hist.size() + 1, 0);
  for (std::size_t i = 0; i < hist.size(); ++i) pre[i + 1] = pre[i] + hist[i];
  const auto ob = static_cast<std::ptrdiff_t>(std::ceil(overlap_m / bin_m));
  auto loaded = [&](std::ptrdiff_t a, std::ptrdiff_t b) {  // owned bins [a, b)
    const auto lo = static_cast<std::size_t>(std::clamp<std::ptrdiff_t>(a - ob, 0, nb));
    const auto hi = static_cast<std::size_t>(std::clamp<std::ptrdiff_t>(b + ob, 0, nb));
    return pre[hi] - pre[lo];
  };
  const std::uint64_t cap = budget_bytes > 0 ? static_cast<std::uint64_t>(static_cast<double>(budget_bytes) / kTileBytesPerPoint)
                                             : std::numeric_limits<std::uint64_t>::max();
  plan.budget_bytes = budget_bytes;
  std::ptrdiff_t a = 0;
  const auto fixed_bins = fixed_length_m > 0 ? std::max<std::ptrdiff_t>(1, static_cast<std::ptrdiff_t>(std::llround(fixed_length_m / bin_m))) : 0;
  while (a < nb) {
    std::ptrdiff_t b = a + 1;
    if (fixed_bins > 0) {
      b = std::min(nb, a + fixed_bins);
      if (nb - b < fixed_bins / 2) b = nb;  // no sliver of a last tile: the previous one takes it
    } else {
      while (b < nb && loaded(a, b + 1) <= cap) ++b;
    }
    if (loaded(a, b) > cap) {
      return fail(Errc::invalid_argument,
                  "--max-memory {}: too small for one tile: chainage {:.1f} to {:.1f} m holds {} points with its {:.1f} m of overlap, which "
                  "needs about {} for the tile alone (give --max-memory of at least {})",
                  budget_text, static_cast<double>(a) * bin_m, static_cast<double>(b) * bin_m, loaded(a, b), overlap_m,
                  tiler_detail::mb(static_cast<double>(loaded(a, b)) * kTileBytesPerPoint),
                  tiler_detail::mb(fixed_bytes + static_cast<double>(loaded(a, b)) * kTileBytesPerPoint * 1.3));
    }
    TilePlan::Tile t;
    t.own_start = static_cast<double>(a) * bin_m;
    t.own_end = b >= nb ? std::max(length, static_cast<double>(b) * bin_m) : static_cast<double>(b) * bin_m;
    t.points = loaded(a, b);
    plan.tiles.push_back(t);
    a = b;
  }
  if (plan.tiles.empty()) plan.tiles.push_back({0.0, length, 0});
  return plan;
}

namespace tiler_detail {

// ---- The state a stage leaves for the next (DIR/.tiles/state.json and state.bin) ------------------------

constexpr const char* kStateVersion = "lithoscan tunnel tiles 1";

template <class T>
void put_pod(std::string& out, const T& v) {
  static_assert(std::is_trivially_copyable_v<T>);
  out.append(reinterpret_cast<const char*>(&v), sizeof v);
}

// Reads the byte blocks of state.bin: each a u64 length and its bytes.
class BlockReader {
 public:
  explicit BlockReader(std::string_view bytes) : rest_(bytes) {}
  Result<std::string_view> next(const char* what) {
    std::uint64_t n = 0;
    if (rest_.size() < sizeof n) return fail(Errc::invalid_argument, "state.bin ends before the {}", what);
    std::memcpy(&n, rest_.data(), sizeof n);
    rest_.remove_prefix(sizeof n);
    if (rest_.size() < n) return fail(Errc::invalid_argument, "state.bin ends inside the {}", what);
    auto block = rest_.substr(0, n);
    rest_.remove_prefix(n);
    return block;
  }

 private:
  std::string_view rest_;
};

void put_block(std::string& out, std::string_view block) {
  put_pod(out, static_cast<std::uint64_t>(block.size()));
  out.append(block);
}

nlohmann::json chainage_json(double s) { return std::isfinite(s) ? nlohmann::json(s) : nlohmann::json(nullptr); }

struct TiledState {
  std::vector<TilePlan::Tile> tiles;
  double overlap = 0;
  std::uint64_t tile_budget = 0;
  Eigen::Vector3d lo = Eigen::Vector3d::Zero();
  ColourRamp ramp;
  ModelFilterCounts counts;
  std::uint64_t consumed = 0, chunks = 0, n_kept = 0;
  nlohmann::json stats, input, timings;
  EvidenceGrid evidence;
  std::string map_state;
  std::vector<SectionRow> rows;

  Result<void> save(const std::filesystem::path& scratch, const TunnelDesign& design) const {
    nlohmann::json j;
    j["version"] = kStateVersion;
    j["design_length_m"] = design.length();
    j["tiles"] = nlohmann::json::array();
    for (const auto& t : tiles) j["tiles"].push_back({chainage_json(t.own_start), chainage_json(t.own_end), t.points});
    j["overlap_m"] = overlap;
    j["tile_budget_bytes"] = tile_budget;
    j["lo"] = {lo.x(), lo.y(), lo.z()};
    j["ramp"] = {ramp.min, ramp.max};
    j["counts"] = {counts.input, counts.kept, counts.outside_span, counts.open_bottom, counts.too_far_inside, counts.too_far_outside};
    j["consumed"] = consumed;
    j["chunks"] = chunks;
    j["kept"] = n_kept;
    j["stats"] = stats;
    j["input"] = input;
    j["timings"] = timings;
    std::string bin;
    std::string ev;
    put_pod(ev, evidence.s0), put_pod(ev, evidence.u0), put_pod(ev, evidence.cell), put_pod(ev, evidence.ns), put_pod(ev, evidence.nu);
    ev.append(reinterpret_cast<const char*>(evidence.outside.data()), evidence.outside.size());
    put_block(bin, ev);
    put_block(bin, map_state);
    static_assert(std::is_trivially_copyable_v<SectionRow>);
    put_block(bin, std::string_view(reinterpret_cast<const char*>(rows.data()), rows.size() * sizeof(SectionRow)));
    LITHOSCAN_TRY(write_file_atomic(scratch / "state.bin", bin));
    return write_file_atomic(scratch / "state.json", j.dump(1) + "\n");
  }

  static Result<TiledState> load(const std::filesystem::path& scratch, const TunnelDesign& design) {
    const auto file = scratch / "state.json";
    auto text = read_file(file);
    if (!text) {
      return fail(Errc::invalid_argument, "{}: no tiled run is prepared in this folder (run the prepare stage first: --stage prepare)",
                  file.parent_path().parent_path().string());
    }
    TiledState st;
    try {
      const auto j = nlohmann::json::parse(*text);
      if (j.at("version") != kStateVersion) return fail(Errc::invalid_argument, "{}: written by another version ({})", file.string(), j.at("version").dump());
      const double length = j.at("design_length_m").get<double>();
      if (std::fabs(length - design.length()) > 1e-9 * std::max(1.0, length)) {
        return fail(Errc::invalid_argument, "{}: prepared for a design of {:.3f} m; this design is {:.3f} m (give the same --design to every stage)",
                    file.string(), length, design.length());
      }
      for (const auto& t : j.at("tiles")) {
        TilePlan::Tile tile;
        tile.own_start = t.at(0).is_null() ? -std::numeric_limits<double>::infinity() : t.at(0).get<double>();
        tile.own_end = t.at(1).is_null() ? std::numeric_limits<double>::infinity() : t.at(1).get<double>();
        tile.points = t.at(2).get<std::uint64_t>();
        st.tiles.push_back(tile);
      }
      st.overlap = j.at("overlap_m").get<double>();
      st.tile_budget = j.at("tile_budget_bytes").get<std::uint64_t>();
      st.lo = Eigen::Vector3d(j.at("lo").at(0).get<double>(), j.at("lo").at(1).get<double>(), j.at("lo").at(2).get<double>());
      st.ramp = ColourRamp{j.at("ramp").at(0).get<double>(), j.at("ramp").at(1).get<double>()};
      const auto& c = j.at("counts");
      st.counts = ModelFilterCounts{c.at(0).get<std::uint64_t>(), c.at(1).get<std::uint64_t>(), c.at(2).get<std::uint64_t>(),
                                    c.at(3).get<std::uint64_t>(), c.at(4).get<std::uint64_t>(), c.at(5).get<std::uint64_t>()};
      st.consumed = j.at("consumed").get<std::uint64_t>();
      st.chunks = j.at("chunks").get<std::uint64_t>();
      st.n_kept = j.at("kept").get<std::uint64_t>();
      st.stats = j.at("stats");
      st.input = j.at("input");
      st.timings = j.at("timings");
    } catch (const std::exception& e) {
      return fail(Errc::invalid_argument, "{}: {}", file.string(), e.what());
    }
    auto bin = read_file(scratch / "state.bin");
    if (!bin) return fail(bin.error());
    BlockReader blocks(*bin);
    auto ev = blocks.next("evidence grid");
    if (!ev) return fail(ev.error());
    constexpr std::size_t head = 3 * sizeof(double) + 2 * sizeof(int);
    if (ev->size() < head) return fail(Errc::invalid_argument, "state.bin: the evidence grid is cut short");
    auto& g = st.evidence;
    std::memcpy(&g.s0, ev->data(), sizeof(double));
    std::memcpy(&g.u0, ev->data() + 8, sizeof(double));
    std::memcpy(&g.cell, ev->data() + 16, sizeof(double));
    std::memcpy(&g.ns, ev->data() + 24, sizeof(int));
    std::memcpy(&g.nu, ev->data() + 24 + sizeof(int), sizeof(int));
    g.outside.assign(ev->begin() + static_cast<std::ptrdiff_t>(head), ev->end());
    if (g.outside.size() != static_cast<std::size_t>(g.ns) * static_cast<std::size_t>(g.nu)) {
      return fail(Errc::invalid_argument, "state.bin: the evidence grid has {} cells, not {} x {}", g.outside.size(), g.ns, g.nu);
    }
    auto map = blocks.next("deviation map");
    if (!map) return fail(map.error());
    st.map_state = std::string(*map);
    auto rows = blocks.next("section rows");
    if (!rows) return fail(rows.error());
    if (rows->size() % sizeof(SectionRow) != 0) return fail(Errc::invalid_argument, "state.bin: the section rows are cut short");
    st.rows.resize(rows->size() / sizeof(SectionRow));
    std::memcpy(st.rows.data(), rows->data(), rows->size());
    return st;
  }
};

// ---- A tile's owned faces (DIR/.tiles/piece-NNNN.bin and .json) ------------------------------------------
// The vertices in the order the owned faces first name them; per face its three local indices and
// whether it lies near the next tile (only those can share a vertex with it).
struct Piece {
  std::vector<Eigen::Vector3d> vertices;
  std::vector<Eigen::Vector3f> normals;
  std::vector<Rgb> colors;
  std::vector<float> deviation;
  std::vector<std::array<std::uint32_t, 3>> faces;
  std::vector<std::uint8_t> near_next;

  [[nodiscard]] std::string bytes() const {
    std::string out;
    put_pod(out, static_cast<std::uint64_t>(vertices.size()));
    put_pod(out, static_cast<std::uint64_t>(faces.size()));
    put_pod(out, static_cast<std::uint8_t>(colors.size() == vertices.size() ? 1 : 0));
    put_pod(out, static_cast<std::uint8_t>(normals.size() == vertices.size() ? 1 : 0));
    for (std::size_t v = 0; v < vertices.size(); ++v) {
      put_pod(out, std::array<double, 3>{vertices[v].x(), vertices[v].y(), vertices[v].z()});
      if (colors.size() == vertices.size()) put_pod(out, colors[v]);
      if (normals.size() == vertices.size()) put_pod(out, std::array<float, 3>{normals[v].x(), normals[v].y(), normals[v].z()});
      put_pod(out, deviation[v]);
    }
    for (std::size_t f = 0; f < faces.size(); ++f) {
      put_pod(out, faces[f]);
      put_pod(out, near_next[f]);
    }
    return out;
  }

  static Result<Piece> parse(std::string_view b, const std::string& name) {
    Piece p;
    std::size_t at = 0;
    bool short_read = false;
    auto get = [&](auto& v) {
      if (at + sizeof v > b.size()) {
        short_read = true;
        return;
      }
      std::memcpy(&v, b.data() + at, sizeof v);
      at += sizeof v;
    };
    std::uint64_t nv = 0, nf = 0;
    std::uint8_t has_colour = 0, has_normal = 0;
    get(nv), get(nf), get(has_colour), get(has_normal);
    if (short_read || nv > b.size() || nf > b.size()) return fail(Errc::invalid_argument, "{}: not a tile piece", name);
    p.vertices.resize(nv);
    p.deviation.resize(nv);
    if (has_colour) p.colors.resize(nv);
    if (has_normal) p.normals.resize(nv);
    for (std::size_t v = 0; v < nv && !short_read; ++v) {
      std::array<double, 3> x{};
      get(x);
      p.vertices[v] = Eigen::Vector3d(x[0], x[1], x[2]);
      if (has_colour) get(p.colors[v]);
      if (has_normal) {
        std::array<float, 3> n{};
        get(n);
        p.normals[v] = Eigen::Vector3f(n[0], n[1], n[2]);
      }
      get(p.deviation[v]);
    }
    p.faces.resize(nf);
    p.near_next.resize(nf);
    for (std::size_t f = 0; f < nf && !short_read; ++f) {
      get(p.faces[f]);
      get(p.near_next[f]);
      for (auto i : p.faces[f]) short_read = short_read || i >= nv;
    }
    if (short_read || at != b.size()) return fail(Errc::invalid_argument, "{}: cut short or damaged", name);
    return p;
  }
};

std::filesystem::path piece_file(const std::filesystem::path& scratch, std::size_t k, const char* ext) {
  return scratch / fmt::format("piece-{:04}.{}", k, ext);
}

struct TiledMemory {
  double base_bytes = 0;
  std::string budget_text;
};

// What a tiled run holds whatever the point count: the grids and the merged mesh.
TiledMemory tiled_memory(const TunnelDesign& design, const TunnelParams& prm, const TileOptions& options, const DeviationMap& map,
                         const EvidenceGrid& evidence) {
  const double length = design.length();
  const double surface_cells = std::ceil(length / 0.1) * std::ceil(design.profile.surface_length() / 0.1);
  const double grid_bytes = surface_cells * 12.0 + static_cast<double>(map.width()) * static_cast<double>(map.height()) * 12.0 +
                            static_cast<double>(evidence.outside.size());
  // The merged mesh: about a vertex per voxel of the developed surface, two faces a vertex, and the
  // manifold and quality checks over it (measured about 200 bytes a vertex).
  const double mesh_bytes = prm.mesh ? length * design.profile.surface_length() / (prm.voxel_m * prm.voxel_m) * 200.0 : 0.0;
  return {96.0 * 1048576.0 + grid_bytes + mesh_bytes, fmt::format("{}", mb(static_cast<double>(options.max_memory_bytes)))};
}

}  // namespace tiler_detail

std::size_t planned_tile_count(const TunnelDesign& design, const TunnelParams& params, double tile_length_m) {
  std::vector<std::uint64_t> hist(static_cast<std::size_t>(std::max(1.0, std::ceil(design.length() / tiler_detail::kBinM))), 1);
  auto plan = plan_tiles(hist, tiler_detail::kBinM, design.length(), tile_overlap_m(params), 0, tile_length_m, "--tile-length");
  return plan ? plan->tiles.size() : 0;
}

Result<std::size_t> tiled_prepare(const TunnelDesign& design, const TunnelParams& prm, const std::vector<std::filesystem::path>& clouds,
                                  const std::filesystem::path& out, const TileOptions& options, const ProgressCallback& progress) {
  using namespace tiler_detail;
  auto log = log::get("tunnel");
  auto tell = [&](const char* stage, double fraction, std::string detail = {}) {
    if (progress) progress(StageProgress{stage, fraction, std::move(detail)});
    log->debug("{} {:.0f} % {}", stage, 100 * fraction, detail);
  };
  if (!prm.truth_file.empty()) {
    return fail(Errc::invalid_argument, "--truth is not available with --max-memory or --tile-length (it needs every point's label in memory)");
  }
  if (options.max_memory_bytes == 0 && !(options.tile_length_m > 0)) {
    return fail(Errc::invalid_argument, "a tiled run needs --max-memory or --tile-length");
  }
  if (clouds.empty()) return fail(Errc::invalid_argument, "the prepare stage needs the clouds");
  const double length = design.length();
  const double threshold = prm.threshold(design);
  const double thr = prm.model_filter ? threshold : std::numeric_limits<double>::max();
  TiledState st;
  st.overlap = tile_overlap_m(prm);

  // What stays in memory whatever the point count: the grids (and, below, the deviations and the mesh).
  SectionGrid sections(design, prm.section_step_m);
  DeviationMap map(design, prm.map_pixel_m, prm.map_pixel_deg);
  EvidenceGrid& evidence = st.evidence;
  evidence.cell = 0.25;
  evidence.ns = std::max(1, static_cast<int>(std::ceil(length / evidence.cell)));
  evidence.nu = std::max(1, static_cast<int>(std::ceil(design.profile.design().length() / evidence.cell)));
  evidence.outside.assign(static_cast<std::size_t>(evidence.ns) * static_cast<std::size_t>(evidence.nu), 0);
  const auto memory = tiled_memory(design, prm, options, map, evidence);
  const double base_bytes = memory.base_bytes;
  const std::string& budget_text = memory.budget_text;
  if (options.max_memory_bytes > 0 && base_bytes >= static_cast<double>(options.max_memory_bytes)) {
    return fail(Errc::invalid_argument,
                "--max-memory {}: too small for one tile: the design's grids and the mesh of its {:.0f} m need about {} before any point",
                budget_text, length, mb(base_bytes));
  }

  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) return fail(Errc::io_error, "{}: cannot create the folder: {}", out.string(), ec.message());
  const auto scratch = out / ".tiles";
  std::filesystem::remove_all(scratch, ec);
  std::filesystem::create_directories(scratch, ec);
  if (ec) return fail(Errc::io_error, "{}: cannot create the scratch folder: {}", scratch.string(), ec.message());

  // ---- Pass 1: stream the inputs ---------------------------------------------------------------------
  auto t0 = Clock::now();
  auto stream = CloudStream::open(clouds);
  if (!stream) return fail(stream.error());
  SpillFile kept_file;
  LITHOSCAN_TRY(kept_file.open(scratch / "kept.bin", "wb"));
  ModelFilterCounts& counts = st.counts;
  std::uint64_t consumed = 0, chunks = 0;
  std::vector<float> dev;  // every kept point's deviation, in input order
  std::vector<std::uint64_t> hist(static_cast<std::size_t>(std::max(1.0, std::ceil(length / kBinM))), 0);
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  bool all_intensity = true, dbl = false;
  double before_min = 0, beyond_max = length;  // chainage reach of the points outside the span
  std::uint64_t before = 0, beyond = 0;
  std::vector<LocatedPoint> located;
  std::vector<FilterReason> reasons;
  std::vector<Record> batch;
  PointCloud chunk;
  for (;;) {
    auto more = stream->next(chunk);
    if (!more) return fail(more.error());
    if (!*more) break;
    if (chunks == 0) {
      if (auto r = check_on_design(design, prm, chunk.points); !r) return fail(r.error());
    }
    const std::size_t n = chunk.size();
    const auto c = model_filter(design, chunk.points, thr, located, reasons, prm.workers);
    const bool has_i = chunk.has_intensity();
    if (!has_i) all_intensity = false;
    batch.clear();
    for (std::size_t i = 0; i < n; ++i) {
      const auto r = reasons[i];
      const auto& lp = located[i];
      if (r == FilterReason::outside_span) {
        const double s = static_cast<double>(lp.s);
        if (s < 0) {
          ++before;
          before_min = std::min(before_min, s);
        } else {
          ++beyond;
          beyond_max = std::max(beyond_max, s);
        }
      }
      const bool keep = prm.model_filter ? r == FilterReason::kept : true;
      if (!keep) {
        if (r == FilterReason::too_far_outside) evidence.mark(static_cast<double>(lp.s), static_cast<double>(lp.u));
        continue;
      }
      const auto& p = chunk.points[i];
      batch.push_back(Record{p.x(), p.y(), p.z(), lp, has_i ? chunk.intensity[i] : 0.0f, consumed + i});
      dev.push_back(lp.deviation);
      lo = lo.cwiseMin(p);
      dbl = dbl || p.cwiseAbs().maxCoeff() > 1.0e4;
      const auto bin = static_cast<std::size_t>(std::clamp(std::floor(static_cast<double>(lp.s) / kBinM), 0.0, static_cast<double>(hist.size() - 1)));
      ++hist[bin];
      if (r == FilterReason::kept) {
        sections.add(lp);
        map.add(lp);
      }
    }
    LITHOSCAN_TRY(kept_file.write(batch.data(), batch.size() * sizeof(Record)));
    ModelFilterCounts cc = c;
    if (!prm.model_filter) {
      cc.kept = n;
      cc.outside_span = cc.open_bottom = cc.too_far_inside = cc.too_far_outside = 0;
    }
    counts.add(cc);
    consumed += n;
    ++chunks;
    tell("pass 1: model filter", 0.0, fmt::format("{} points", consumed));
  }
  LITHOSCAN_TRY(kept_file.finish(false));
  st.timings["model_filter_s"] = seconds_since(t0);
  if (consumed == 0) {
    if (stream->points_in_files() == 0) return fail(Errc::invalid_argument, "the clouds have no points");
    return fail(Errc::invalid_argument, "all {} points are NaN or infinite", stream->points_in_files());
  }
  const double on_design = static_cast<double>(counts.kept) / static_cast<double>(consumed);
  if (prm.model_filter && on_design < prm.min_on_design_fraction) {
    return fail(report_parts::not_on_design(counts, threshold, length));
  }
  // A design that does not cover the input: more than 5 % of the points before its start or beyond its end.
  if (prm.model_filter && static_cast<double>(before + beyond) > 0.05 * static_cast<double>(consumed)) {
    const double off = design.chainage_offset_m;
    return fail(Errc::invalid_argument,
                "{}: the design does not cover the input: it spans chainage {:.2f} to {:.2f} m, but {} of {} points ({:.1f} %) lie outside it "
                "({} before its start, down to chainage {:.2f} m; {} beyond its end, up to chainage {:.2f} m); give a design that covers the "
                "scan or cut the cloud to the design",
                design.source.empty() ? std::string("--design") : design.source, off, off + length, before + beyond, consumed,
                100.0 * static_cast<double>(before + beyond) / static_cast<double>(consumed), before, off + before_min, beyond,
                off + beyond_max);
  }

  // ---- Tiles -----------------------------------------------------------------------------------------
  const std::uint64_t n_kept = dev.size();
  const double dev_bytes = 8.0 * static_cast<double>(n_kept);  // dev, and the percentiles' copy of it
  if (options.max_memory_bytes > 0) {
    const double left = static_cast<double>(options.max_memory_bytes) - base_bytes - dev_bytes;
    if (left <= 0) {
      return fail(Errc::invalid_argument, "--max-memory {}: too small for one tile: the grids, the mesh and the {} deviations need about {}",
                  budget_text, n_kept, mb(base_bytes + dev_bytes));
    }
    st.tile_budget = static_cast<std::uint64_t>(left);
  }
  auto plan = plan_tiles(hist, kBinM, length, st.overlap, st.tile_budget, options.tile_length_m, budget_text, base_bytes + dev_bytes);
  if (!plan) return fail(plan.error());
  auto& tiles = plan->tiles;
  tiles.front().own_start = -std::numeric_limits<double>::infinity();
  tiles.back().own_end = std::numeric_limits<double>::infinity();
  tell("tiles", 1.0, fmt::format("{} tiles", tiles.size()));

  // ---- Pass 2: deviation.ply and the tile files --------------------------------------------------------
  t0 = Clock::now();
  st.ramp = ramp_limits(dev, prm.ramp, prm.ramp_low_pct, prm.ramp_high_pct);
  const ColourRamp ramp = st.ramp;
  const double overlap = st.overlap;
  {
    SpillFile in;
    LITHOSCAN_TRY(in.open(scratch / "kept.bin", "rb"));
    std::vector<SpillFile> tile_files(tiles.size());
    for (std::size_t k = 0; k < tiles.size(); ++k) LITHOSCAN_TRY(tile_files[k].open(scratch / fmt::format("tile-{:04}.bin", k), "wb"));
    DeviationPlyWriter ply;
    LITHOSCAN_TRY(ply.open(out / "deviation.ply", n_kept, dbl, all_intensity, report_parts::deviation_ply_comments(ramp)));
    std::vector<Record> buf(1 << 15);
    std::vector<double> starts(tiles.size());
    for (std::size_t k = 0; k < tiles.size(); ++k) starts[k] = tiles[k].own_start;
    for (;;) {
      const std::size_t got = in.read(buf.data(), buf.size());
      if (got == 0) break;
      for (std::size_t i = 0; i < got; ++i) {
        const auto& r = buf[i];
        LITHOSCAN_TRY(ply.add(r, ramp(static_cast<double>(r.loc.deviation)),
                              static_cast<float>(static_cast<double>(r.loc.s) + design.chainage_offset_m)));
        const double s = static_cast<double>(r.loc.s);
        // Tiles whose loaded range [own_start - overlap, own_end + overlap) holds s.
        auto k = static_cast<std::size_t>(std::upper_bound(starts.begin(), starts.end(), s - overlap) - starts.begin());
        k = k > 0 ? k - 1 : 0;
        for (; k < tiles.size() && tiles[k].own_start - overlap <= s; ++k) {
          if (s < tiles[k].own_end + overlap) LITHOSCAN_TRY(tile_files[k].write(&r, sizeof r));
        }
      }
    }
    // (the tile files are synced: with --stage, another process on another node reads them)
    for (auto& f : tile_files) LITHOSCAN_TRY(f.finish(true));
    LITHOSCAN_TRY(ply.finish());
  }
  std::filesystem::remove(scratch / "kept.bin", ec);
  st.timings["write_deviation_s"] = seconds_since(t0);
  tell("deviation", 1.0, fmt::format("{} points", n_kept));

  st.tiles = tiles;
  st.lo = lo;
  st.consumed = consumed;
  st.chunks = chunks;
  st.n_kept = n_kept;
  st.stats = report_parts::deviation_stats_json(dev, prm.allowable_error_m.value_or(design.allowable_error_m));
  st.rows = sections.rows();
  st.map_state = map.state();
  if (prm.input.is_null()) {
    std::vector<std::string> names;
    for (const auto& f : clouds) names.push_back(f.string());
    st.input = {{"file", clouds.size() == 1 ? nlohmann::json(names.front()) : nlohmann::json(names)},
                {"format", stream->formats().size() == 1 ? nlohmann::json(stream->formats().front()) : nlohmann::json(stream->formats())},
                {"points_in_file", stream->points_in_files()},
                {"dropped_non_finite", stream->dropped_non_finite()},
                {"unit", "m"}};
  } else {
    st.input = prm.input;
  }
  LITHOSCAN_TRY(st.save(scratch, design));
  return tiles.size();
}

namespace tiler_detail {
// Tile k of a prepared run whose state is loaded (once for every tile of a one-process run).
Result<void> tile_stage(const TunnelDesign& design, const TunnelParams& prm, const std::filesystem::path& out, std::size_t k,
                        const TiledState& st, const ProgressCallback& progress) {
  const auto scratch = out / ".tiles";
  if (k >= st.tiles.size()) {
    return fail(Errc::invalid_argument, "--tile {}: the prepared run has {} tiles (0 to {})", k, st.tiles.size(), st.tiles.size() - 1);
  }
  const auto tile_t0 = Clock::now();
  const auto& tile = st.tiles[k];
  const double overlap = st.overlap;
  const ColourRamp ramp = st.ramp;
  std::error_code ec;
  std::vector<Eigen::Vector3d> pts;
  std::vector<LocatedPoint> loc;
  const auto file = scratch / fmt::format("tile-{:04}.bin", k);
  {
    SpillFile in;
    LITHOSCAN_TRY(in.open(file, "rb"));
    const auto bytes = std::filesystem::file_size(file, ec);
    pts.reserve(ec ? 0 : static_cast<std::size_t>(bytes / sizeof(Record)));
    loc.reserve(pts.capacity());
    std::vector<Record> buf(1 << 15);
    for (;;) {
      const std::size_t got = in.read(buf.data(), buf.size());
      if (got == 0) break;
      for (std::size_t i = 0; i < got; ++i) {
        pts.emplace_back(buf[i].x, buf[i].y, buf[i].z);
        loc.push_back(buf[i].loc);
      }
    }
  }
  auto owns = [&](double s) { return s >= tile.own_start && s < tile.own_end; };
  auto t0 = Clock::now();
  std::vector<std::uint32_t> sample;
  if (prm.voxel_filter) {
    sample = improved_voxel_filter(pts, prm.voxel_m, prm.voxel_anchor, st.lo).kept;
  } else {
    sample.resize(pts.size());
    for (std::size_t i = 0; i < pts.size(); ++i) sample[i] = static_cast<std::uint32_t>(i);
  }
  std::uint64_t owned_samples = 0;
  for (auto i : sample) owned_samples += owns(static_cast<double>(loc[i].s)) ? 1 : 0;
  const double voxel_s = seconds_since(t0);
  double mesh_s = 0, colour_s = 0;
  Piece piece;
  SurfaceResult surface;
  if (prm.mesh && sample.size() >= 3) {
    t0 = Clock::now();
    std::vector<Eigen::Vector3d> sp(sample.size());
    std::vector<float> ss(sample.size()), su(sample.size()), sd(sample.size());
    for (std::size_t j = 0; j < sample.size(); ++j) {
      const auto i = sample[j];
      sp[j] = pts[i];
      ss[j] = loc[i].s;
      su[j] = loc[i].u;
      sd[j] = loc[i].deviation;
    }
    surface = reconstruct_surface({sp, ss, su, sd, &design, &st.evidence}, report_parts::surface_params(prm));
    mesh_s = seconds_since(t0);
    auto& m = surface.mesh;
    if (prm.colour_mesh && !m.vertices.empty()) {
      t0 = Clock::now();
      PointCloud rendered;
      rendered.points = std::move(pts);
      rendered.colors.resize(loc.size());
      for (std::size_t i = 0; i < loc.size(); ++i) rendered.colors[i] = ramp(static_cast<double>(loc[i].deviation));
      report_parts::colour_mesh_vertices(m, rendered, prm.colour_neighbours, prm.workers);
      pts = std::move(rendered.points);
      colour_s = seconds_since(t0);
    }
    // The faces whose centroid's chainage this tile owns, their vertices in the order they first name them.
    const auto& vdev = m.scalars.at("deviation");
    const bool has_colour = m.colors.size() == m.vertices.size();
    const bool has_normal = m.normals.size() == m.vertices.size();
    std::vector<std::uint32_t> to_local(m.vertices.size(), std::numeric_limits<std::uint32_t>::max());
    for (const auto& f : m.faces) {
      const Eigen::Vector3d c = (m.vertices[f[0]] + m.vertices[f[1]] + m.vertices[f[2]]) / 3.0;
      const double cs = design.locate(c).s;
      if (!owns(cs)) continue;
      std::array<std::uint32_t, 3> g{};
      for (int j = 0; j < 3; ++j) {
        const auto v = f[static_cast<std::size_t>(j)];
        if (to_local[v] == std::numeric_limits<std::uint32_t>::max()) {
          to_local[v] = static_cast<std::uint32_t>(piece.vertices.size());
          piece.vertices.push_back(m.vertices[v]);
          if (has_colour) piece.colors.push_back(m.colors[v]);
          if (has_normal) piece.normals.push_back(m.normals[v]);
          piece.deviation.push_back(vdev[v]);
        }
        g[static_cast<std::size_t>(j)] = to_local[v];
      }
      piece.faces.push_back(g);
      piece.near_next.push_back(cs >= tile.own_end - overlap ? 1 : 0);
    }
  }
  const double tile_s = seconds_since(tile_t0);
  nlohmann::json j{{"tile", {{"chainage_start_m", std::isfinite(tile.own_start) ? nlohmann::json(tile.own_start + design.chainage_offset_m) : nlohmann::json(nullptr)},
                             {"chainage_end_m", std::isfinite(tile.own_end) ? nlohmann::json(tile.own_end + design.chainage_offset_m) : nlohmann::json(nullptr)},
                             {"points_loaded", loc.size()},
                             {"voxel_kept_owned", owned_samples},
                             {"faces_owned", piece.faces.size()},
                             {"seconds", tile_s}}},
                   {"surface", {surface.delaunay_triangles, surface.alpha_faces, surface.holes, surface.holes_filled, surface.holes_open_openings,
                                surface.holes_open_too_large, surface.inserted_points, surface.bowties_split}},
                   {"seconds", {surface.triangulate_s, surface.alpha_s, surface.optimize_s, voxel_s, mesh_s, colour_s}}};
  LITHOSCAN_TRY(write_file_atomic(piece_file(scratch, k, "bin"), piece.bytes()));
  LITHOSCAN_TRY(write_file_atomic(piece_file(scratch, k, "json"), j.dump() + "\n"));
  if (progress) {
    progress(StageProgress{"tiles", static_cast<double>(k + 1) / static_cast<double>(st.tiles.size()),
                           fmt::format("tile {} of {}: {} points, {:.1f} s", k + 1, st.tiles.size(), loc.size(), tile_s)});
  }
  return {};
}
}  // namespace tiler_detail

Result<void> tiled_tile(const TunnelDesign& design, const TunnelParams& prm, const std::filesystem::path& out, std::size_t k,
                        const ProgressCallback& progress) {
  auto st = tiler_detail::TiledState::load(out / ".tiles", design);
  if (!st) return fail(st.error());
  return tiler_detail::tile_stage(design, prm, out, k, *st, progress);
}

Result<Outputs> tiled_merge(const TunnelDesign& design, const TunnelParams& prm, const std::filesystem::path& out, const TileOptions& options,
                            const ProgressCallback& progress) {
  using namespace tiler_detail;
  const auto merge_t0 = Clock::now();
  const auto scratch = out / ".tiles";
  auto loaded = TiledState::load(scratch, design);
  if (!loaded) return fail(loaded.error());
  const TiledState& st = *loaded;
  std::error_code ec;
  // Every tile must be there: the merge never runs on part of the tunnel.
  std::vector<std::size_t> missing;
  for (std::size_t k = 0; k < st.tiles.size(); ++k) {
    if (!std::filesystem::exists(piece_file(scratch, k, "json"), ec)) missing.push_back(k);
  }
  if (!missing.empty()) {
    return fail(Errc::invalid_argument, "{}: {} of {} tiles are not done (tiles {}): run --stage tile --tile K for each first", out.string(),
                missing.size(), st.tiles.size(), fmt::join(missing, ", "));
  }
  nlohmann::json timings = st.timings;
  Outputs result;
  result.files.push_back(out / "deviation.ply");
  DeviationMap map(design, prm.map_pixel_m, prm.map_pixel_deg);
  LITHOSCAN_TRY(map.restore(st.map_state));

  TriangleMesh merged;
  std::vector<float> merged_dev;
  SurfaceResult sums;
  std::uint64_t voxel_kept = 0;
  nlohmann::json tile_json = nlohmann::json::array();
  std::unordered_map<PosKey, std::uint32_t, PosHash> previous, current;
  double voxel_s = 0, mesh_s = 0, colour_s = 0;
  for (std::size_t k = 0; k < st.tiles.size(); ++k) {
    auto meta_text = read_file(piece_file(scratch, k, "json"));
    if (!meta_text) return fail(meta_text.error());
    auto bytes = read_file(piece_file(scratch, k, "bin"));
    if (!bytes) return fail(bytes.error());
    auto piece = Piece::parse(*bytes, piece_file(scratch, k, "bin").string());
    if (!piece) return fail(piece.error());
    try {
      const auto meta = nlohmann::json::parse(*meta_text);
      tile_json.push_back(meta.at("tile"));
      voxel_kept += meta.at("tile").at("voxel_kept_owned").get<std::uint64_t>();
      const auto& c = meta.at("surface");
      sums.delaunay_triangles += c.at(0).get<std::uint64_t>();
      sums.alpha_faces += c.at(1).get<std::uint64_t>();
      sums.holes += c.at(2).get<std::uint64_t>();
      sums.holes_filled += c.at(3).get<std::uint64_t>();
      sums.holes_open_openings += c.at(4).get<std::uint64_t>();
      sums.holes_open_too_large += c.at(5).get<std::uint64_t>();
      sums.inserted_points += c.at(6).get<std::uint64_t>();
      sums.bowties_split += c.at(7).get<std::uint64_t>();
      const auto& sec = meta.at("seconds");
      sums.triangulate_s += sec.at(0).get<double>();
      sums.alpha_s += sec.at(1).get<double>();
      sums.optimize_s += sec.at(2).get<double>();
      voxel_s += sec.at(3).get<double>();
      mesh_s += sec.at(4).get<double>();
      colour_s += sec.at(5).get<double>();
    } catch (const std::exception& e) {
      return fail(Errc::invalid_argument, "{}: {}", piece_file(scratch, k, "json").string(), e.what());
    }
    // The owned faces; vertices joined to the previous tile's where the coordinates are the same.
    const bool has_colour = piece->colors.size() == piece->vertices.size();
    const bool has_normal = piece->normals.size() == piece->vertices.size();
    std::vector<std::uint32_t> to_global(piece->vertices.size(), std::numeric_limits<std::uint32_t>::max());
    current.clear();
    for (std::size_t f = 0; f < piece->faces.size(); ++f) {
      const bool near_next = piece->near_next[f] != 0;
      std::array<std::uint32_t, 3> g{};
      for (int j = 0; j < 3; ++j) {
        const auto v = piece->faces[f][static_cast<std::size_t>(j)];
        if (to_global[v] == std::numeric_limits<std::uint32_t>::max()) {
          const auto key = pos_key(piece->vertices[v]);
          if (auto it = previous.find(key); it != previous.end()) {
            to_global[v] = it->second;
          } else {
            to_global[v] = static_cast<std::uint32_t>(merged.vertices.size());
            merged.vertices.push_back(piece->vertices[v]);
            if (has_colour) merged.colors.push_back(piece->colors[v]);
            if (has_normal) merged.normals.push_back(piece->normals[v]);
            merged_dev.push_back(piece->deviation[v]);
          }
          if (near_next) current.emplace(key, to_global[v]);
        } else if (near_next) {
          current.emplace(pos_key(piece->vertices[v]), to_global[v]);
        }
        g[static_cast<std::size_t>(j)] = to_global[v];
      }
      merged.faces.push_back(g);
    }
    std::swap(previous, current);
  }
  timings["voxel_filter_s"] = voxel_s;
  timings["reconstruct_s"] = sums.triangulate_s + sums.alpha_s;
  timings["optimize_s"] = sums.optimize_s;
  timings["mesh_total_s"] = mesh_s;
  if (prm.colour_mesh) timings["colour_mesh_s"] = colour_s;

  // ---- Merge ---------------------------------------------------------------------------------------------
  nlohmann::json mesh_json;
  std::uint64_t map_from_mesh = 0;
  auto t0 = Clock::now();
  if (prm.mesh && !merged.faces.empty()) {
    merged.scalars["deviation"] = std::move(merged_dev);
    sums.mesh = std::move(merged);
    formats::PlyWriteOptions o;
    o.comments = report_parts::mesh_ply_comments(prm);
    LITHOSCAN_TRY(formats::write_ply(out / "mesh.ply", sums.mesh, o));
    result.files.push_back(out / "mesh.ply");
    timings["write_mesh_s"] = seconds_since(t0);
    map_from_mesh = map.fill_from_mesh(sums.mesh, sums.mesh.scalars.at("deviation"));
    mesh_json = report_parts::mesh_checks_json(sums);
    // delaunay_triangles ... inserted_points: summed over the tiles, their overlaps included.
    mesh_json["stage_counts_summed_over_tiles"] = true;
    sums.mesh = TriangleMesh{};
  }
  t0 = Clock::now();
  LITHOSCAN_TRY(write_sections_csv(out / "sections.csv", st.rows));
  result.files.push_back(out / "sections.csv");
  timings["sections_s"] = seconds_since(t0);
  t0 = Clock::now();
  auto png = map.render_png(st.ramp, fmt::format("DEVIATION FROM DESIGN{}", design.name.empty() ? "" : ": " + design.name));
  if (!png) return fail(png.error());
  LITHOSCAN_TRY(write_file_atomic(out / "deviation-map.png", *png));
  result.files.push_back(out / "deviation-map.png");
  timings["map_s"] = seconds_since(t0);

  TunnelParams with_input = prm;
  with_input.input = st.input;
  nlohmann::json report = report_parts::report_json({.design = &design, .params = &with_input, .counts = &st.counts, .consumed = st.consumed,
                                                     .sectors = st.chunks, .deviation_points = st.n_kept, .voxel_kept = voxel_kept,
                                                     .ramp = st.ramp, .stats = &st.stats, .rows = &st.rows, .map = &map,
                                                     .map_from_mesh = map_from_mesh, .mesh_json = &mesh_json});
  report["tiles"] = {{"count", st.tiles.size()},
                     {"overlap_m", st.overlap},
                     {"max_memory_bytes", options.max_memory_bytes},
                     {"tile_budget_bytes", st.tile_budget},
                     {"tile_length_m", options.tile_length_m},
                     {"tiles", tile_json}};
  // The stages' seconds (in one process: its run time; as separate jobs: the work, not the waits).
  double tile_seconds = 0;
  for (const auto& t : tile_json) tile_seconds += t.value("seconds", 0.0);
  timings["tiles_s"] = tile_seconds;
  timings["total_s"] = timings.value("model_filter_s", 0.0) + timings.value("write_deviation_s", 0.0) + tile_seconds + seconds_since(merge_t0);
  LITHOSCAN_TRY(report_parts::write_report(out, std::move(report), std::move(timings), result));
  if (!options.keep_scratch) std::filesystem::remove_all(scratch, ec);
  if (progress) progress(StageProgress{"merge", 1.0, fmt::format("{} tiles merged", st.tiles.size())});
  return result;
}

Result<Outputs> run_tiled(const TunnelDesign& design, const TunnelParams& prm, const std::vector<std::filesystem::path>& clouds,
                          const std::filesystem::path& out, const TileOptions& options, const ProgressCallback& progress) {
  struct ScratchGuard {  // removed also when a stage fails (the merge removes it when all went well)
    std::filesystem::path dir;
    bool keep;
    ~ScratchGuard() {
      std::error_code e;
      if (!keep) std::filesystem::remove_all(dir, e);
    }
  } guard{out / ".tiles", options.keep_scratch};
  auto count = tiled_prepare(design, prm, clouds, out, options, progress);
  if (!count) return fail(count.error());
  auto st = tiler_detail::TiledState::load(guard.dir, design);  // once for every tile
  if (!st) return fail(st.error());
  for (std::size_t k = 0; k < *count; ++k) LITHOSCAN_TRY(tiler_detail::tile_stage(design, prm, out, k, *st, progress));
  return tiled_merge(design, prm, out, options, progress);
}

}  // namespace lithoscan::processing::tunnel
