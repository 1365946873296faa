// SPDX-License-Identifier: GPL-3.0-or-later
// E57 (ASTM E2807, 3D imaging data exchange): a reader of every data3D scan (cartesian or spherical
// coordinates, intensity, colour, invalid states), each scan's pose applied, and a writer of one cloud as
// one scan. The XML section is parsed with pugixml; the CRC-32C of every 1024-byte page is checked. Counts, offsets and lengths from the file are checked against the file size before anything
// is allocated by them. Called by read_point_cloud() (point_cloud_io.hpp), `lithoscan convert` and
// `lithoscan inspect`. An E57Reader is thread-bound; the free functions are safe from any thread.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"

namespace lithoscan::formats {

// One field of a scan's record prototype.
struct E57Field {
  std::string name;     // cartesianX, sphericalRange, intensity, colorRed, ...
  std::string type;     // Float, ScaledInteger, Integer
  bool single = false;  // Float precision="single"
  std::int64_t minimum = 0, maximum = 0;  // Integer / ScaledInteger raw limits
  double scale = 1.0, offset = 0.0;       // ScaledInteger
  int bits = 0;                           // bits a value in the bitpack stream
};

struct E57Scan {
  std::string guid, name, description;
  std::uint64_t records = 0;
  std::uint64_t section_offset = 0;  // physical offset of the compressed vector section
  bool has_pose = false;
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();
  std::vector<E57Field> fields;
  bool spherical = false;  // coordinates are sphericalRange/Azimuth/Elevation
  std::optional<std::pair<double, double>> color_limits, intensity_limits;
};

class E57Reader {
 public:
  // Reads the file header and the XML section (every page of them CRC-checked) and each scan's
  // compressed vector header.
  static Result<E57Reader> open(const std::filesystem::path& file);
  E57Reader(E57Reader&&) noexcept;
  E57Reader& operator=(E57Reader&&) noexcept;
  ~E57Reader();

  [[nodiscard]] const std::vector<E57Scan>& scans() const noexcept { return scans_; }
  [[nodiscard]] std::uint32_t version_major() const noexcept { return major_; }
  [[nodiscard]] std::uint32_t version_minor() const noexcept { return minor_; }
  [[nodiscard]] const std::string& library_version() const noexcept { return library_; }
  [[nodiscard]] std::uint64_t images() const noexcept { return images_; }
  // The root's coordinateMetadata: the coordinate reference system (WKT, an EPSG code) or empty.
  [[nodiscard]] const std::string& coordinate_metadata() const noexcept { return coordinate_metadata_; }

  // Appends scan `index`'s valid points to `cloud`, the pose applied (coordinates in the file's frame).
  // Colour is scaled to 0-255 by the scan's limits; intensity is kept as stored. Returns the number of
  // points dropped as invalid (cartesianInvalidState / sphericalInvalidState 2, or non-finite).
  Result<std::uint64_t> read_scan(std::size_t index, PointCloud& cloud);
  // Checks the CRC of every page not read yet (image blobs, unused space): read_e57() calls it, so a
  // file read whole has had every one of its pages checked.
  Result<void> verify_all_pages();

  struct Impl;

 private:
  E57Reader() = default;
  std::unique_ptr<Impl> impl_;
  std::vector<E57Scan> scans_;
  std::uint32_t major_ = 0, minor_ = 0;
  std::string library_;
  std::uint64_t images_ = 0;
  std::string coordinate_metadata_;
};

// All scans (or only scan `scan`) as one cloud; an E57 without points is an error.
Result<LoadedCloud> read_e57(const std::filesystem::path& file, std::optional<std::size_t> scan = std::nullopt);

struct E57WriteOptions {
  // The scan's pose: the cloud's points are in the scanner's frame, R p + t in the file's frame.
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();
  std::string name = "scan 0";
  bool spherical = false;  // sphericalRange / Azimuth / Elevation instead of cartesianX / Y / Z
  // The file's coordinateMetadata (the coordinate reference system, e.g. WKT); a file has one: the
  // first scan's is written.
  std::string coordinate_metadata;
};
// One cloud as one E57 scan: cartesian coordinates as double Floats, intensity (Float) and colour
// (Integer 0-255) when the cloud has them, and the pose. Pages carry their CRC-32C.
Result<void> write_e57(const std::filesystem::path& file, const PointCloud& cloud, const E57WriteOptions& options = {});
// Several scans, each with its own pose (a multi-station survey), in one file.
struct E57ScanToWrite {
  const PointCloud* cloud = nullptr;
  E57WriteOptions options;
};
Result<void> write_e57(const std::filesystem::path& file, std::span<const E57ScanToWrite> scans);

// CRC-32C (Castagnoli), as E57 pages carry it.
std::uint32_t crc32c(const std::uint8_t* data, std::size_t n) noexcept;

}  // namespace lithoscan::formats
