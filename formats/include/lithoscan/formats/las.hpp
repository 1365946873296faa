// SPDX-License-Identifier: GPL-3.0-or-later
// LAS 1.0-1.4 (ASPRS LASer file format, R15 for 1.4): a streaming reader of point formats 0-10 and a
// LAS 1.4 writer with the Extra Bytes VLR. LasReader checks every header count and offset against the
// file size before it allocates anything, then hands out the points in chunks (a 2 GB file is never in
// memory at once); LAZ files (formats/laz.hpp) come through the same reader, decompressed chunk by chunk.
// LasPoints holds every field of a record exactly (decode and encode are inverses, so re-writing a file
// reproduces its point records byte for byte); to_cloud() maps them to a PointCloud for processing.
// Called by read_point_cloud() (point_cloud_io.hpp), `lithoscan convert` and `lithoscan inspect`.
// A LasReader is thread-bound (one caller at a time); the free functions are safe from any thread.
#pragma once

#include <array>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"
#include "lithoscan/formats/point_cloud_io.hpp"

namespace lithoscan::formats {

struct LasHeader {
  std::uint8_t version_major = 1, version_minor = 4;
  std::uint16_t file_source_id = 0, global_encoding = 0;
  std::array<std::uint8_t, 16> guid{};
  std::string system_identifier, generating_software;
  std::uint16_t creation_day = 0, creation_year = 0;
  std::uint16_t header_size = 375;
  std::uint32_t offset_to_points = 375;
  std::uint32_t number_of_vlrs = 0;
  std::uint8_t point_format = 6;       // 0-10, the compression bits removed
  bool compressed = false;             // LAZ: bit 7 (or 6) of the point format byte was set
  std::uint16_t record_length = 30;
  std::uint64_t point_count = 0;       // the 1.4 64-bit count when present, else the legacy one
  std::array<std::uint64_t, 15> points_by_return{};
  std::array<double, 3> scale{0.001, 0.001, 0.001}, offset{0, 0, 0}, min{0, 0, 0}, max{0, 0, 0};
  std::uint64_t waveform_offset = 0, evlr_offset = 0;
  std::uint32_t evlr_count = 0;
};

struct LasVlr {
  std::string user_id;
  std::uint16_t record_id = 0;
  std::string description;
  std::vector<std::uint8_t> data;
  bool extended = false;  // an EVLR (after the points)
};

// One Extra Bytes descriptor (LAS 1.4 R15, table 24); data types 1-10 and the deprecated 11-30.
struct LasExtraBytes {
  std::uint8_t data_type = 9;  // 0 = undocumented bytes (`options` holds their count)
  std::uint8_t options = 0;    // bit 0 no_data, 1 min, 2 max, 3 scale, 4 offset
  std::string name, description;
  std::array<double, 3> scale{1, 1, 1}, offset{0, 0, 0};
  std::array<std::uint8_t, 24> no_data{}, min{}, max{};  // raw as stored
  [[nodiscard]] int elements() const noexcept;            // 1-3
  [[nodiscard]] int element_size() const noexcept;        // bytes of one element
  [[nodiscard]] int size() const noexcept { return elements() * element_size(); }
};

// Size in bytes of a record of `format` without extra bytes (0 for an unknown format).
int las_point_size(int format) noexcept;
bool las_has_gps_time(int format) noexcept;
bool las_has_rgb(int format) noexcept;
bool las_has_nir(int format) noexcept;
bool las_has_wave_packet(int format) noexcept;

// Every field of the records, one vector per field (vectors of fields the format lacks stay empty).
struct LasPoints {
  std::vector<std::int32_t> x, y, z;  // scaled integers as stored
  std::vector<std::uint16_t> intensity;
  std::vector<std::uint8_t> return_number, number_of_returns;
  std::vector<std::uint8_t> scan_direction, edge_of_flight_line;
  std::vector<std::uint8_t> classification;  // 5 bits in formats 0-5, 8 bits in 6-10
  std::vector<std::uint8_t> class_flags;     // synthetic 1, key-point 2, withheld 4, overlap 8 (6-10 only)
  std::vector<std::uint8_t> scanner_channel; // 6-10
  std::vector<std::uint8_t> user_data;
  std::vector<std::int16_t> scan_angle;      // formats 0-5: the rank in degrees; 6-10: units of 0.006 deg
  std::vector<std::uint16_t> point_source_id;
  std::vector<double> gps_time;
  std::vector<std::uint16_t> red, green, blue, nir;
  std::vector<std::uint8_t> wave_packet;     // 29 bytes a point, as stored
  std::vector<std::uint8_t> extra;           // extra_size bytes a point, as stored
  std::size_t extra_size = 0;
  int format = 6;

  [[nodiscard]] std::size_t size() const noexcept { return x.size(); }
  void clear();
  void reserve(std::size_t n);
};

// Decodes `n` records of `record_length` bytes (format `format`) and appends them to `out`.
void decode_las_records(const std::uint8_t* records, std::size_t n, int format, std::size_t record_length, LasPoints& out);
// Encodes point k of `p` into `record` (record_length = las_point_size(p.format) + p.extra_size bytes).
void encode_las_record(const LasPoints& p, std::size_t k, std::uint8_t* record);

class LazDecoder;  // laz.hpp

class LasReader {
 public:
  // Reads and checks the header, the VLRs and (1.4) the EVLRs; no point is read yet.
  static Result<LasReader> open(const std::filesystem::path& file);
  LasReader(LasReader&&) noexcept;
  LasReader& operator=(LasReader&&) noexcept;
  ~LasReader();

  [[nodiscard]] const LasHeader& header() const noexcept { return header_; }
  [[nodiscard]] const std::vector<LasVlr>& vlrs() const noexcept { return vlrs_; }
  [[nodiscard]] const std::vector<LasExtraBytes>& extra_bytes() const noexcept { return extra_; }
  [[nodiscard]] std::uint64_t points_remaining() const noexcept { return header_.point_count - read_; }
  [[nodiscard]] const std::filesystem::path& file() const noexcept { return file_; }
  [[nodiscard]] std::uint64_t file_size() const noexcept { return file_size_; }

  // Replaces `out` with the next up to `max_points` points; returns how many (0 at the end).
  Result<std::size_t> read(LasPoints& out, std::size_t max_points = 1 << 16);

 private:
  LasReader() = default;
  std::filesystem::path file_;
  std::FILE* fp_ = nullptr;
  std::uint64_t file_size_ = 0;
  LasHeader header_;
  std::vector<LasVlr> vlrs_;
  std::vector<LasExtraBytes> extra_;
  std::uint64_t read_ = 0;
  std::vector<std::uint8_t> buffer_;
  std::unique_ptr<LazDecoder> laz_;
};

// A whole file in memory in its own representation (small files, `convert` from LAS to LAS, tests).
struct LasFile {
  LasHeader header;
  std::vector<LasVlr> vlrs;  // VLRs and EVLRs as read (the writer re-creates the Extra Bytes VLR)
  std::vector<LasExtraBytes> extra_bytes;
  LasPoints points;
};
Result<LasFile> read_las_file(const std::filesystem::path& file);

// The WKT of a LASF_Projection 2112 record (up to its terminating null), and the first such record's
// among `vlrs` (empty when there is none). read_las() puts it into the comments as "crs: WKT".
std::string las_wkt_of(const LasVlr& vlr);
std::string las_crs_wkt(const std::vector<LasVlr>& vlrs);

// The cloud of a LAS/LAZ file: coordinates scale * X + offset in double precision; intensity; colour
// (16-bit values reduced to 8 bits, or taken as they are when the whole file stays within 0-255);
// scalars classification, return_number, number_of_returns, gps_time with gps_time_lo (the double
// split into two floats: float(t) and the rest, together t to ~1 us at 1e9 s; las_gps_time() adds them;
// gps_time_lo only when some time is not a float),
// nir, and user_data, point_source_id, scan_angle_deg, scanner_channel, class_flags when any point has
// a non-zero value; each Extra Bytes field under its name (scale and offset applied).
Result<LoadedCloud> read_las(const std::filesystem::path& file);
// The GPS times of a cloud in double precision: gps_time + gps_time_lo (a cloud from PLY, PCD or E57
// carries both columns as they were written); zeros when the cloud has no gps_time column.
std::vector<double> las_gps_time(const PointCloud& cloud);
// Appends the points of one chunk to `cloud` as read_las() does (colours as 16-bit >> 8; the mostly-zero
// fields get a column from the first chunk where one is non-zero, the earlier points zeros).
void append_to_cloud(const LasPoints& p, const LasHeader& h, const std::vector<LasExtraBytes>& extra, PointCloud& cloud);

// Writes a LAS 1.4 file with the header, the VLRs and the points of `las`. Point records are written as
// they are (byte-identical to the file they were read from); the header's counts, bounds, offsets and
// the Extra Bytes VLR are recomputed.
Result<void> write_las(const std::filesystem::path& file, const LasFile& las);
// LAS/LAZ to LAS 1.4 record for record, streaming: the input is read twice (counts and bounds, then
// the records), one chunk in memory at a time. Returns the number of points.
Result<std::uint64_t> copy_las(const std::filesystem::path& in, const std::filesystem::path& out);

struct LasWriteOptions {
  std::optional<double> scale;  // default: 0.1 mm for metres (0.1 um for um), coarser if the extent needs it
  std::optional<std::array<double, 3>> offset;  // default: the minimum, rounded down to whole units
  std::string system_identifier = "lithoscan";
  std::string generating_software = "lithoscan";
  std::vector<std::string> comments;  // stored as a "lithoscan" VLR (record 1) of text
  std::string crs_wkt;  // the coordinate reference system as OGC WKT: the WKT VLR (LASF_Projection 2112)
};
// A cloud as LAS 1.4, point format 6 (7 with colour; 8 with a "nir" scalar). The scalars named as
// read_las() names them fill their fields; every other scalar becomes a float Extra Bytes field.
Result<void> write_las(const std::filesystem::path& file, const PointCloud& cloud, const LasWriteOptions& options = {});
LasFile cloud_to_las(const PointCloud& cloud, const LasWriteOptions& options = {});

}  // namespace lithoscan::formats
