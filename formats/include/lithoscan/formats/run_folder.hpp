// SPDX-License-Identifier: GPL-3.0-or-later
// The files of a run folder that readers other than the engine need: a laser scan's stored sectors
// (sectors/sSS_kKKKK.ply, truth/sSS_kKKKK.ply). The engine writes them (acquisition/laser_scan.hpp);
// the processing runner reads them back to re-run a step on a stored run, and a resume to re-feed
// processing. Kept here, below both, because processing never includes acquisition.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "lithoscan/core/error.hpp"
#include "lithoscan/core/geometry.hpp"

namespace lithoscan::formats {

// "s03_k0012.ply": station 3, sector 12.
std::string sector_file_name(std::uint32_t station, std::uint32_t sector);

// A sector stored in a run folder: sectors/sSS_kKKKK.ply (and truth/sSS_kKKKK.ply from a simulator).
struct StoredSector {
  std::uint32_t station = 0, index = 0;
  std::filesystem::path file, truth;  // truth: empty when there is none
};
// The stored sectors of a run folder in scan order (station, then sector); none when there are none.
std::vector<StoredSector> stored_sectors(const std::filesystem::path& folder);
// Reads a stored sector back: points (metres) and, from the file's comments, station, index,
// sectors_total, azimuths and dropped returns.
Result<PointSector> read_stored_sector(const StoredSector& stored);

}  // namespace lithoscan::formats
