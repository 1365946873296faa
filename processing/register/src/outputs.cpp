// SPDX-License-Identifier: GPL-3.0-or-later
// The files of a registration (register.hpp: write_outputs) and the `register` processing step.
#include <map>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/formats/e57.hpp"
#include "lithoscan/formats/ply.hpp"
#include "lithoscan/models/station_poses.hpp"
#include "lithoscan/processing/register.hpp"

namespace lithoscan::processing::registration {

Result<std::vector<std::filesystem::path>> write_outputs(const std::filesystem::path& dir, std::span<const std::string> names,
                                                          std::span<const PointCloud> local_clouds, const RegisterResult& result,
                                                          bool write_e57, nlohmann::json extra_report) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return fail(Errc::io_error, "{}: cannot create the output folder: {}", dir.string(), ec.message());
  std::vector<std::filesystem::path> files;
  std::vector<StationPose> poses;
  for (std::size_t i = 0; i < result.poses.size(); ++i) poses.push_back({names[i], result.poses[i]});
  LITHOSCAN_TRY(write_file_atomic(dir / "poses.csv", format_station_poses(poses)));
  files.push_back(dir / "poses.csv");
  nlohmann::json report = report_json(names, result);
  if (extra_report.is_object()) {
    for (auto it = extra_report.begin(); it != extra_report.end(); ++it) report[it.key()] = it.value();
  }
  LITHOSCAN_TRY(write_file_atomic(dir / "report.json", report.dump(2) + "\n"));
  files.push_back(dir / "report.json");
  PointCloud all;
  for (std::size_t i = 0; i < local_clouds.size(); ++i) {
    PointCloud c = local_clouds[i];
    for (auto& p : c.points) p = result.poses[i] * p;
    for (auto& nrm : c.normals) nrm = (result.poses[i].linear() * nrm.cast<double>()).cast<float>();
    c.scalars["station"].assign(c.size(), static_cast<float>(i));
    if (i == 0) {
      all = std::move(c);
    } else {
      all.append(c);
    }
  }
  formats::PlyWriteOptions po;
  po.comments.push_back(fmt::format("{} scans registered by lithoscan register; scalar station = index in poses.csv", local_clouds.size()));
  LITHOSCAN_TRY(formats::write_ply(dir / "registered.ply", all, po));
  files.push_back(dir / "registered.ply");
  if (write_e57) {
    std::vector<formats::E57ScanToWrite> scans;
    for (std::size_t i = 0; i < local_clouds.size(); ++i) {
      formats::E57ScanToWrite w;
      w.cloud = &local_clouds[i];
      w.options.name = names[i];
      w.options.rotation = Eigen::Quaterniond(result.poses[i].linear());
      w.options.translation = result.poses[i].translation();
      scans.push_back(w);
    }
    LITHOSCAN_TRY(formats::write_e57(dir / "registered.e57", std::span<const formats::E57ScanToWrite>(scans)));
    files.push_back(dir / "registered.e57");
  }
  return files;
}

namespace {

// Collects the sectors of each station; registers the stations when the scan ends.
class RegisterConsumer final : public SectorConsumer {
 public:
  explicit RegisterConsumer(RegisterOptions o) : options_(std::move(o)) {}

  Result<void> consume(const PointSector& sector) override {
    collect_sector(stations_[sector.station], sector);
    return {};
  }

  Result<Outputs> finish(const std::filesystem::path& out_dir, const ProgressCallback& progress) override {
    if (stations_.size() < 2) {
      return fail(Errc::invalid_argument, "processing 'register': the scan has {} station(s); registration needs at least two", stations_.size());
    }
    if (progress) progress({"register", 0.0, fmt::format("{} stations", stations_.size())});
    std::vector<std::string> names;
    std::vector<PointCloud> clouds;
    for (auto& [index, cloud] : stations_) {
      names.push_back(fmt::format("station_{:02d}", index));
      clouds.push_back(std::move(cloud));
    }
    std::vector<ScanInput> inputs;
    for (std::size_t i = 0; i < clouds.size(); ++i) inputs.push_back({names[i], clouds[i].points, Eigen::Isometry3d::Identity()});
    auto r = register_scans(inputs, options_);
    if (!r) return fail(r.error());
    nlohmann::json extra;
    extra["poses_are"] = "corrections of the plan's station poses (the sectors are stored in the project frame)";
    auto files = write_outputs(out_dir, names, clouds, *r, false, extra);
    if (!files) return fail(files.error());
    if (progress) progress({"register", 1.0, fmt::format("rms {:.4f} m", r->rms_m)});
    Outputs out;
    out.files = std::move(*files);
    out.report = report_json(names, *r);
    return out;
  }

 private:
  RegisterOptions options_;
  std::map<std::uint32_t, PointCloud> stations_;
};

}  // namespace

std::unique_ptr<SectorConsumer> make_register_consumer(RegisterOptions options) {
  return std::make_unique<RegisterConsumer>(std::move(options));
}

}  // namespace lithoscan::processing::registration
