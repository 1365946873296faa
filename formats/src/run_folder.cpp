// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/formats/run_folder.hpp"

#include <algorithm>
#include <cstdio>

#include <fmt/format.h>

#include "lithoscan/formats/ply.hpp"

namespace lithoscan::formats {
namespace fs = std::filesystem;

std::string sector_file_name(std::uint32_t station, std::uint32_t sector) { return fmt::format("s{:02}_k{:04}.ply", station, sector); }

std::vector<StoredSector> stored_sectors(const fs::path& folder) {
  std::vector<StoredSector> out;
  std::error_code ec;
  for (fs::directory_iterator it(folder / "sectors", ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    unsigned station = 0, index = 0;
    char tail = 0;
    // sSS_kKKKK.ply, written atomically (a temporary file is renamed), so a listed file is complete.
    if (std::sscanf(name.c_str(), "s%u_k%u.ply%c", &station, &index, &tail) != 2 || name.size() < 10 ||
        name.compare(name.size() - 4, 4, ".ply") != 0) {
      continue;
    }
    StoredSector st{station, index, it->path(), {}};
    if (fs::exists(folder / "truth" / name, ec)) st.truth = folder / "truth" / name;
    out.push_back(std::move(st));
  }
  std::sort(out.begin(), out.end(), [](const StoredSector& a, const StoredSector& b) {
    return a.station != b.station ? a.station < b.station : a.index < b.index;
  });
  return out;
}

Result<PointSector> read_stored_sector(const StoredSector& stored) {
  auto ply = read_ply(stored.file);
  if (!ply) return fail(ply.error());
  PointSector s;
  s.station = stored.station;
  s.index = stored.index;
  s.points = std::move(ply->vertices);
  if (s.points.unit.empty()) s.points.unit.assign(1, 'm');  // (= "m" trips g++ 12's false -Wrestrict at -O3)
  for (const auto& c : ply->comments) {
    unsigned k = 0, n = 0;
    double a = 0, b = 0;
    unsigned long long d = 0;
    if (std::sscanf(c.c_str(), "sector %u of %u", &k, &n) == 2) s.sectors_total = n;
    else if (std::sscanf(c.c_str(), "azimuth_deg %lf %lf", &a, &b) == 2) {
      s.azimuth_start_deg = a;
      s.azimuth_end_deg = b;
    } else if (std::sscanf(c.c_str(), "dropped_returns %llu", &d) == 1) {
      s.dropped_returns = d;
    }
  }
  return s;
}

}  // namespace lithoscan::formats
