// SPDX-License-Identifier: GPL-3.0-or-later
// Internal to the daemon library: RunManager's state that its parts share (the active run, the live
// view, a reprocessing job) and the JSON helpers of its API answers. RunManager is split by concern:
// manager.cpp (submission, the executor, run control), api_json.cpp (what the API answers about runs,
// devices and health), live_view.cpp (the live preview), metrics.cpp (Prometheus text).
#pragma once

#include <chrono>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <variant>

#include <nlohmann/json.hpp>

#include "lithoscan/core/files.hpp"
#include "lithoscan/daemon/manager.hpp"
#include "alerts.hpp"

namespace lithoscan::daemon {

// (An internal header of the daemon library's own files, so the short names are fine here.)
namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

struct RunManager::Active {
  std::string id;
  acquisition::AcquisitionEngine* engine = nullptr;
  acquisition::LaserScanEngine* scan_engine = nullptr;
  acquisition::RunControl* control = nullptr;  // the running engine's, whichever kind it is
  ProcessingPipeline* pipeline = nullptr;
  Clock::time_point started = Clock::now();
  std::uint32_t first_slice = 0;
  bool interrupting = false;
};

// Newest-wins: one slot, overwritten by every stored slice; PNGs encoded on demand, cached per slice.
struct RunManager::LiveView {
  std::mutex mutex;
  std::shared_ptr<const FrameSet> frames;
  std::vector<std::string> channels;
  std::uint64_t version = 0;
  std::uint64_t viewed_version = 0;
  std::uint64_t replaced_unviewed = 0;  // slices overwritten before anyone looked (previews only)
  std::map<std::string, std::pair<std::uint64_t, RunManager::SharedBytes>> png;
  // Single flight: the slice version whose PNG one request is encoding, per channel; the others wait
  // for it on `encoded` rather than encode the same slice again (ten consoles: one encoding a slice).
  std::map<std::string, std::uint64_t> encoding;
  std::condition_variable encoded;
  // Laser scans: the newest sector, and where the tunnel step keeps its live deviation map.
  bool laser = false;
  std::shared_ptr<const PointSector> sector;
  fs::path live_map;
};

struct RunManager::Reprocessing {
  std::string id;
  std::unique_ptr<ProcessingPipeline> pipeline;
  RunResults results;
  std::thread thread;
  bool done = false;
};

inline std::string now_utc() { return utc_timestamp(std::chrono::system_clock::now()); }

inline ApiError api_error(Error e, json detail = json::object()) { return ApiError{std::move(e), std::move(detail)}; }

inline std::unexpected<ApiError> api_fail(Error e, json detail = json::object()) { return std::unexpected(api_error(std::move(e), std::move(detail))); }

inline json queue_json(const QueueCounters& c) {
  return {{"depth", c.depth}, {"high_water", c.high_water}, {"capacity", c.capacity}, {"pushed", c.pushed},
          {"popped", c.popped}, {"dropped", c.dropped}, {"push_timeouts", c.push_timeouts}};
}

inline json value_json(const hal::PropertyValue& v) {
  return std::visit([](const auto& x) { return json(x); }, v);
}

// What a property accepts: the error detail of a refused write, and part of every property's JSON.
inline json spec_detail(const hal::PropertySpec& s) {
  json d{{"property", s.name}, {"constraint", s.constraint_text()}};
  if (!s.allowed.empty()) {
    json a = json::array();
    for (const auto& v : s.allowed) a.push_back(value_json(v));
    d["allowed"] = a;
  }
  if (s.lower) d["lower"] = *s.lower;
  if (s.upper) d["upper"] = *s.upper;
  if (!s.unit.empty()) d["unit"] = s.unit;
  return d;
}

inline json property_json(const hal::Property& p) {
  const auto& s = p.spec;
  json j = spec_detail(s);
  j.erase("property");
  j.update({{"name", s.name}, {"type", hal::property_type_name(s.type)}, {"unit", s.unit}, {"value", value_json(p.value)},
            {"description", s.description}, {"read_only", s.read_only}, {"pre_init_only", s.pre_init_only}});
  return j;
}

}  // namespace lithoscan::daemon
