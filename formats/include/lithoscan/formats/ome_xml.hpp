// SPDX-License-Identifier: GPL-3.0-or-later
// OME-XML (schema 2016-06) for the stacks Lithoscan writes, and the subset it reads back from stacks
// others wrote (sizes, dimension order, physical sizes with their units, channel names).
#pragma once

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/frame.hpp"

namespace lithoscan::formats {

struct OmeChannel {
  std::string name;
  std::optional<double> excitation_nm;
};

struct OmePlane {
  std::uint32_t the_z = 0;
  std::uint32_t the_c = 0;
  double position_z_um = 0.0;
  double delta_t_s = 0.0;
  // The stage position of the plane (a tile's), written as PositionX/PositionY with their units when set.
  std::optional<double> position_x_um;
  std::optional<double> position_y_um;
};

struct OmeMetadata {
  std::string image_name = "stack";
  std::uint32_t width = 0;
  std::uint32_t height = 0;
  std::uint32_t slices = 0;          // SizeZ: slices stored so far
  PixelType pixel_type = PixelType::u8;
  std::uint8_t significant_bits = 8;
  VoxelSize voxel{};
  std::vector<OmeChannel> channels;  // SizeC; planes are stored XYCZT (channel fastest)
  std::string dimension_order = "XYCZT";
  std::chrono::system_clock::time_point acquisition_date{};
  // Instrument description (optional).
  std::string microscope_model;
  std::string objective_name;
  std::optional<double> objective_magnification;
  std::optional<double> objective_na;
  std::string objective_immersion;
  std::optional<double> laser_nm;
  std::vector<OmePlane> planes;
  bool plane_positions_xy = false;  // planes carry PositionX/PositionY: ome_xml_capacity leaves room for them
  std::vector<std::pair<std::string, std::string>> annotations;  // a MapAnnotation: scan_hz, zoom, ...
};

// The XML document. `planes` and `slices` describe what is stored now.
std::string make_ome_xml(const OmeMetadata& meta);

// Upper bound of make_ome_xml's size for `slices` slices with the same fields.
std::size_t ome_xml_capacity(const OmeMetadata& meta, std::uint32_t slices);

// Reads sizes, order, physical sizes (converted to um) and channel names. Fails when the text is not
// OME-XML or lacks the Pixels element.
Result<OmeMetadata> parse_ome_xml(std::string_view xml);

// XML-escapes text for attributes and elements.
std::string xml_escape(std::string_view text);

}  // namespace lithoscan::formats
