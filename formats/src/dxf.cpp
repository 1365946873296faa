// SPDX-License-Identifier: GPL-3.0-or-later
// DXF output through libdxflib (the only translation unit that includes it). The section order and
// the tables follow dxflib's documented writing sequence for an AC1015 file: HEADER, TABLES (VPORT,
// LTYPE, LAYER, STYLE, VIEW, UCS, APPID, DIMSTYLE, BLOCK_RECORD), BLOCKS (model and paper space),
// ENTITIES, OBJECTS.
#include "lithoscan/formats/dxf.hpp"

#include <cmath>
#include <memory>
#include <set>
#include <system_error>

#include <dl_dxf.h>
#include <fmt/format.h>

namespace lithoscan::formats {
namespace {

Result<void> dxf_check(const DxfDrawing& d) {
  std::set<std::string> names{"0"};
  for (const auto& l : d.layers) {
    if (l.name.empty()) return fail(Errc::invalid_argument, "DXF: a layer without a name");
    names.insert(l.name);
  }
  auto known = [&](const std::string& layer, const char* what) -> Result<void> {
    if (!names.contains(layer)) return fail(Errc::invalid_argument, "DXF: a {} on layer '{}', which is not in the layer table", what, layer);
    return {};
  };
  for (const auto& p : d.polylines) {
    LITHOSCAN_TRY(known(p.layer, "polyline"));
    if (p.vertices.size() < 2) return fail(Errc::invalid_argument, "DXF: a polyline on layer '{}' with {} vertex", p.layer, p.vertices.size());
  }
  for (const auto& l : d.lines) LITHOSCAN_TRY(known(l.layer, "line"));
  for (const auto& t : d.texts) LITHOSCAN_TRY(known(t.layer, "text"));
  return {};
}

}  // namespace

Result<void> write_dxf(const std::filesystem::path& file, const DxfDrawing& drawing) {
  LITHOSCAN_TRY(dxf_check(drawing));
  const auto tmp = std::filesystem::path(file.string() + ".tmp");
  {
    DL_Dxf dxf;
    std::unique_ptr<DL_WriterA> dw(dxf.out(tmp.c_str(), DL_Codes::AC1015));
    if (!dw || dw->openFailed()) return fail(Errc::io_error, "{}: cannot create the DXF file", file.string());
    dxf.writeHeader(*dw);
    dw->dxfString(9, "$INSUNITS");  // drawing units: metres
    dw->dxfInt(70, 6);
    dw->sectionEnd();

    dw->sectionTables();
    dxf.writeVPort(*dw);
    dw->tableLinetypes(3);
    dxf.writeLinetype(*dw, DL_LinetypeData("BYBLOCK", "BYBLOCK", 0, 0, 0.0));
    dxf.writeLinetype(*dw, DL_LinetypeData("BYLAYER", "BYLAYER", 0, 0, 0.0));
    dxf.writeLinetype(*dw, DL_LinetypeData("CONTINUOUS", "Continuous", 0, 0, 0.0));
    dw->tableEnd();
    dw->tableLayers(static_cast<int>(drawing.layers.size()) + 1);
    dxf.writeLayer(*dw, DL_LayerData("0", 0), DL_Attributes("", DL_Codes::black, 100, "CONTINUOUS", 1.0));
    for (const auto& l : drawing.layers) {
      if (l.name == "0") continue;
      dxf.writeLayer(*dw, DL_LayerData(l.name, 0), DL_Attributes("", l.colour, 100, "CONTINUOUS", 1.0));
    }
    dw->tableEnd();
    dw->tableStyle(1);
    dxf.writeStyle(*dw, DL_StyleData("Standard", 0, 0.0, 1.0, 0.0, 0, 2.5, "txt", ""));
    dw->tableEnd();
    dxf.writeView(*dw);
    dxf.writeUcs(*dw);
    dw->tableAppid(1);
    dxf.writeAppid(*dw, "ACAD");
    dw->tableEnd();
    dxf.writeDimStyle(*dw, 1, 1, 1, 1, 1);
    dxf.writeBlockRecord(*dw);
    dw->tableEnd();
    dw->sectionEnd();

    dw->sectionBlocks();
    dxf.writeBlock(*dw, DL_BlockData("*Model_Space", 0, 0.0, 0.0, 0.0));
    dxf.writeEndBlock(*dw, "*Model_Space");
    dxf.writeBlock(*dw, DL_BlockData("*Paper_Space", 0, 0.0, 0.0, 0.0));
    dxf.writeEndBlock(*dw, "*Paper_Space");
    dxf.writeBlock(*dw, DL_BlockData("*Paper_Space0", 0, 0.0, 0.0, 0.0));
    dxf.writeEndBlock(*dw, "*Paper_Space0");
    dw->sectionEnd();

    dw->sectionEntities();
    auto attributes = [](const std::string& layer) { return DL_Attributes(layer, 256, -1, "BYLAYER", 1.0); };  // colour and type by layer
    for (const auto& p : drawing.polylines) {
      dxf.writePolyline(*dw, DL_PolylineData(static_cast<int>(p.vertices.size()), 0, 0, p.closed ? 1 : 0), attributes(p.layer));
      for (const auto& v : p.vertices) dxf.writeVertex(*dw, DL_VertexData(v.p.x(), v.p.y(), 0.0, v.bulge));
      dxf.writePolylineEnd(*dw);
    }
    for (const auto& l : drawing.lines) {
      dxf.writeLine(*dw, DL_LineData(l.a.x(), l.a.y(), 0.0, l.b.x(), l.b.y(), 0.0), attributes(l.layer));
    }
    for (const auto& t : drawing.texts) {
      const int h = t.align == DxfText::Align::left ? 0 : t.align == DxfText::Align::centre ? 1 : 2;
      dxf.writeText(*dw, DL_TextData(t.at.x(), t.at.y(), 0.0, t.at.x(), t.at.y(), 0.0, t.height, 1.0, 0, h, 0, t.text, "Standard", 0.0),
                    attributes(t.layer));
    }
    dw->sectionEnd();
    dxf.writeObjects(*dw);
    dxf.writeObjectsEnd(*dw);
    dw->dxfEOF();
    dw->close();
  }
  std::error_code ec;
  std::filesystem::rename(tmp, file, ec);
  if (ec) {
    std::filesystem::remove(tmp, ec);
    return fail(Errc::io_error, "{}: cannot write the DXF file: {}", file.string(), ec.message());
  }
  return {};
}

}  // namespace lithoscan::formats
