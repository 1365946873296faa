// SPDX-License-Identifier: GPL-3.0-or-later
// DXF files read back by two independent readers for the tests: libdxflib's own (a DL_CreationAdapter
// that records layers, polylines with their vertices, lines and texts) and, where Debian's python3-ezdxf
// is installed, ezdxf through /usr/bin/python3 (a JSON summary per layer).
#pragma once

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include <dl_creationadapter.h>
#include <dl_dxf.h>
#include <nlohmann/json.hpp>

#include "test_support.hpp"

namespace lithoscan::test {

// What was read (plain data: dxflib's adapter itself must not be copied, it owns a raw pointer).
struct DxfReadBack {
  struct Vertex {
    double x = 0, y = 0, bulge = 0;
  };
  struct Polyline {
    std::string layer;
    bool closed = false;
    unsigned declared = 0;  // the vertex count in the entity's header
    std::vector<Vertex> vertices;
  };
  struct Line {
    std::string layer;
    double x1 = 0, y1 = 0, x2 = 0, y2 = 0;
  };
  struct Text {
    std::string layer, text;
    double x = 0, y = 0, height = 0;
  };
  std::map<std::string, int> layers;  // name -> colour
  std::vector<Polyline> polylines;
  std::vector<Line> lines;
  std::vector<Text> texts;

  [[nodiscard]] std::vector<const Polyline*> on(const std::string& layer) const {
    std::vector<const Polyline*> r;
    for (const auto& p : polylines) {
      if (p.layer == layer) r.push_back(&p);
    }
    return r;
  }
};

struct DxfRecorder : DL_CreationAdapter {
  DxfReadBack* r = nullptr;
  void addLayer(const DL_LayerData& d) override { r->layers[d.name] = getAttributes().getColor(); }
  void addPolyline(const DL_PolylineData& d) override {
    r->polylines.push_back({getAttributes().getLayer(), (d.flags & 1) != 0, d.number, {}});
  }
  void addVertex(const DL_VertexData& d) override {
    if (!r->polylines.empty()) r->polylines.back().vertices.push_back({d.x, d.y, d.bulge});
  }
  void addLine(const DL_LineData& d) override { r->lines.push_back({getAttributes().getLayer(), d.x1, d.y1, d.x2, d.y2}); }
  void addText(const DL_TextData& d) override {
    // Centred texts carry their position in the alignment point.
    const bool aligned = d.hJustification != 0 || d.vJustification != 0;
    r->texts.push_back({getAttributes().getLayer(), d.text, aligned ? d.apx : d.ipx, aligned ? d.apy : d.ipy, d.height});
  }
};

// Reads `file` with libdxflib's reader; nullopt when dxflib cannot open it.
inline std::optional<DxfReadBack> read_dxf_back(const std::filesystem::path& file) {
  DxfReadBack r;
  DxfRecorder rec;
  rec.r = &r;
  DL_Dxf dxf;
  if (!dxf.in(file.string(), &rec)) return std::nullopt;
  return r;
}

// The data rows of a sections.csv as the strings it prints.
inline std::vector<std::vector<std::string>> sections_csv_fields(const std::filesystem::path& file) {
  std::ifstream in(file);
  std::vector<std::vector<std::string>> rows;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#' || line.starts_with("chainage")) continue;
    std::vector<std::string> f;
    std::stringstream ls(line);
    for (std::string x; std::getline(ls, x, ',');) f.push_back(x);
    rows.push_back(f);
  }
  return rows;
}

inline bool have_ezdxf() { return std::system("/usr/bin/python3 -c 'import ezdxf' >/dev/null 2>&1") == 0; }

// ezdxf's view of the modelspace: {"layers": [...], "polylines": {layer: [vertex counts]},
// "lines": {layer: n}, "texts": {layer: [strings]}, "closed": {layer: n closed}, "audit_errors": n}.
inline nlohmann::json ezdxf_summary(const std::filesystem::path& file) {
  const auto script = file.string() + ".summary.py";
  {
    std::ofstream py(script);
    py << R"(import json, sys
import ezdxf
doc = ezdxf.readfile(sys.argv[1])
out = {"layers": sorted(l.dxf.name for l in doc.layers), "polylines": {}, "lines": {}, "texts": {}, "closed": {},
       "audit_errors": len(doc.audit().errors)}
for e in doc.modelspace():
    layer = e.dxf.layer
    if e.dxftype() == "LWPOLYLINE":
        out["polylines"].setdefault(layer, []).append(len(e))
        out["closed"][layer] = out["closed"].get(layer, 0) + (1 if e.closed else 0)
    elif e.dxftype() == "LINE":
        out["lines"][layer] = out["lines"].get(layer, 0) + 1
    elif e.dxftype() == "TEXT":
        out["texts"].setdefault(layer, []).append(e.dxf.text)
print(json.dumps(out))
)";
  }
  const auto r = run("/usr/bin/python3 '" + script + "' '" + file.string() + "'");
  if (r.exit_code != 0) return nlohmann::json{{"error", r.err}};
  return nlohmann::json::parse(r.out);
}

}  // namespace lithoscan::test
