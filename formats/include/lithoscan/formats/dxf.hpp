// SPDX-License-Identifier: GPL-3.0-or-later
// A 2D drawing written as DXF (AutoCAD 2000, AC1015) with Debian's libdxflib, which stays inside
// formats/src/dxf.cpp: layers with an AutoCAD colour index, polylines (LWPOLYLINE, arcs as bulges),
// lines and single-line texts. Used for the tunnel's cross sections (`lithoscan tunnel --sections-dxf`,
// docs/file-formats.md). Coordinates in drawing units (metres here); z = 0.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "lithoscan/core/error.hpp"

namespace lithoscan::formats {

struct DxfLayer {
  std::string name;
  int colour = 7;  // AutoCAD colour index: 1 red, 2 yellow, 3 green, 4 cyan, 5 blue, 6 magenta, 7 white/black
};

struct DxfVertex {
  Eigen::Vector2d p = Eigen::Vector2d::Zero();
  double bulge = 0.0;  // to the next vertex: tan(included angle / 4), + counter-clockwise; 0 = straight
};

struct DxfPolyline {
  std::string layer;
  std::vector<DxfVertex> vertices;
  bool closed = false;  // the last vertex joins the first (not repeated)
};

struct DxfLine {
  std::string layer;
  Eigen::Vector2d a = Eigen::Vector2d::Zero(), b = Eigen::Vector2d::Zero();
};

struct DxfText {
  enum class Align : std::uint8_t { left, centre, right };
  std::string layer;
  Eigen::Vector2d at = Eigen::Vector2d::Zero();  // the baseline's left end, centre or right end
  double height = 0.2;
  std::string text;  // one line, ASCII
  Align align = Align::left;
};

struct DxfDrawing {
  std::vector<DxfLayer> layers;  // layer "0" is always written; entities must name a listed layer
  std::vector<DxfPolyline> polylines;
  std::vector<DxfLine> lines;
  std::vector<DxfText> texts;
};

// Writes `drawing` to `file` (through a temporary file renamed into place). An entity on a layer that
// is not listed, or a polyline of fewer than two vertices, is an invalid_argument error.
Result<void> write_dxf(const std::filesystem::path& file, const DxfDrawing& drawing);

}  // namespace lithoscan::formats
