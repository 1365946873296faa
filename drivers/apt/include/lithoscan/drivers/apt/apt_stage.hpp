// SPDX-License-Identifier: GPL-3.0-or-later
// The "apt" back end of the xy_stage role: a Thorlabs XY stage of two single-axis APT motor controllers
// (e.g. two KDC101 driving an MTS50-Z8 pair, or Z825B actuators on a manual XY platform), each on its
// own serial port (apt_axis.hpp). Positions in um convert to encoder counts with counts_per_um (from a
// `stage_model:` preset or the profile), travel limits from the preset or travel_x_um / travel_y_um.
//
// A move sends MOT_MOVE_ABSOLUTE to both controllers; the stage is busy until both status updates
// (MOT_REQ_DCSTATUSUPDATE, polled) show no motion and both MOT_MOVE_COMPLETED arrived, then for
// settle_ms. A controller that stops at a limit switch, reports a position error (a stall) or an error
// (HW_RICHRESPONSE) fails the move with the axis and port; homing (MOT_MOVE_HOME) waits for both
// MOT_MOVE_HOMED. Profile keys: docs/hardware.md "Thorlabs APT xy stage". Threads: as every Device.
#pragma once

#include <chrono>
#include <memory>
#include <mutex>

#include "lithoscan/drivers/apt/apt_axis.hpp"
#include "lithoscan/hal/registry.hpp"
#include "lithoscan/hal/roles.hpp"

namespace lithoscan::drivers::apt {

struct AptStageOptions {
  AptAxisOptions x, y;
  double acceleration_um_s2 = 1500.0;
  double x_min_um = 0.0, x_max_um = 25000.0, y_min_um = 0.0, y_max_um = 25000.0;
  double max_speed_um_s = 2600.0;  // Z8 motors: 2.6 mm/s
  bool home_on_init = false;
};

class AptStage final : public hal::XyStage {
 public:
  AptStage(std::string name, AptStageOptions options);
  ~AptStage() override;

  [[nodiscard]] bool busy() const override;
  [[nodiscard]] Result<bool> poll_busy() const override;
  [[nodiscard]] std::vector<hal::DeviceCounter> counters() const override;

 protected:
  Result<void> on_initialize() override;
  Result<void> on_shutdown() override;
  Result<void> on_set(const hal::PropertySpec& spec, const hal::PropertyValue& value) override;
  Result<void> begin_move(double x_um, double y_um) override;
  Result<void> begin_home() override;
  Result<void> halt() override;
  [[nodiscard]] std::pair<double, double> read_position() const override;

 private:
  const AptStageOptions options_;
  std::unique_ptr<AptAxis> x_, y_;
  mutable std::mutex state_mutex_;
  mutable bool moving_ = false, homing_ = false, settling_ = false;
  mutable std::chrono::steady_clock::time_point settled_at_{};
};

}  // namespace lithoscan::drivers::apt

namespace lithoscan::backends {
// Registers backend "apt" for role xy_stage (drivers/usb registers "apt" for focus_drive).
void register_apt_stage(hal::Registry& registry);
}  // namespace lithoscan::backends
