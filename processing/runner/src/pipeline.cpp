// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/processing/runner/pipeline.hpp"

#include "lithoscan/core/crash_point.hpp"
#include "lithoscan/core/log.hpp"

namespace lithoscan::processing {

ProcessingPipeline::ProcessingPipeline(std::vector<StepBinding> bindings, std::filesystem::path run_folder, std::size_t capacity,
                                       std::chrono::milliseconds timeout, PipelineCallbacks callbacks)
    : bindings_(std::move(bindings)),
      failed_(bindings_.size()),
      folder_(std::move(run_folder)),
      timeout_(timeout),
      callbacks_(std::move(callbacks)),
      queue_(capacity) {
  if (!bindings_.empty()) thread_ = std::thread([this] { loop(); });
}

ProcessingPipeline::~ProcessingPipeline() {
  cancel();
  wait();
}

Result<void> ProcessingPipeline::feed(std::uint32_t index, std::shared_ptr<const FrameSet> frames) {
  return push(Item{index, std::move(frames), nullptr}, "slice");
}

Result<void> ProcessingPipeline::feed_sector(std::uint32_t index, std::shared_ptr<const PointSector> sector) {
  return push(Item{index, nullptr, std::move(sector)}, "sector");
}

Result<void> ProcessingPipeline::push(Item item, const char* unit) {
  if (bindings_.empty()) return {};
  const std::uint32_t index = item.index;
  const auto status = queue_.push(std::move(item), timeout_);
  if (status == QueueStatus::timeout) {
    const auto c = queue_.counters();
    return fail(Errc::resource_exhausted,
                "processing did not keep up: the queue of {} {}s stayed full for {} ms at {} {} ({} consumed, high water {})",
                c.capacity, unit, timeout_.count(), unit, index, consumed_.load(), c.high_water);
  }
  if (status == QueueStatus::closed) return fail(Errc::aborted, "processing was stopped");
  return {};
}

void ProcessingPipeline::finish() { queue_.close(); }

void ProcessingPipeline::cancel() {
  cancelled_ = true;
  queue_.close();
}

std::vector<StepResult> ProcessingPipeline::wait() {
  if (thread_.joinable()) thread_.join();
  return results_;
}

void ProcessingPipeline::loop() {
  auto log = log::get("processing");
  Item item;
  while (true) {
    const auto status = queue_.pop(item, std::chrono::milliseconds(500));
    if (status == QueueStatus::timeout) continue;
    if (status == QueueStatus::closed || cancelled_) break;
    if (delay_.count() > 0) std::this_thread::sleep_for(delay_);
    for (std::size_t i = 0; i < bindings_.size(); ++i) {
      if (failed_[i]) continue;
      auto& b = bindings_[i];
      if (b.sector_consumer) {
        if (!item.sector) {
          failed_[i] = Error{Errc::internal, fmt::format("item {} is not a sector", item.index)};
        } else if (auto r = b.sector_consumer->consume(*item.sector); !r) {
          failed_[i] = r.error().with_context(fmt::format("processing {}", b.step));
          log->error("{}", failed_[i]->describe());
        }
        continue;
      }
      if (!item.frames || b.channel_index >= item.frames->size() || !b.consumer) {
        failed_[i] = Error{Errc::internal, fmt::format("slice {} lacks channel {}", item.index, b.channel)};
        continue;
      }
      if (auto r = b.consumer->consume((*item.frames)[b.channel_index], item.index); !r) {
        failed_[i] = r.error().with_context(fmt::format("processing {} ({})", b.step, b.channel));
        log->error("{}", failed_[i]->describe());
      }
    }
    item.frames.reset();
    item.sector.reset();
    ++consumed_;
  }
  if (cancelled_) return;
  for (std::size_t i = 0; i < bindings_.size(); ++i) {
    auto& b = bindings_[i];
    StepResult r{b.step, b.channel, failed_[i], {}, 0.0};
    if (!r.error) {
      crash::point(crash::Point::processing_finish);
      const auto t0 = std::chrono::steady_clock::now();
      const auto progress = [&](const StageProgress& p) {
        if (callbacks_.on_progress) callbacks_.on_progress(b.step, p);
      };
      auto out = b.sector_consumer ? b.sector_consumer->finish(folder_ / "results" / b.step, progress)
                                   : b.consumer->finish(folder_ / "results" / b.step, progress);
      r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      if (!out) {
        r.error = out.error().with_context(b.channel.empty() ? fmt::format("processing {}", b.step)
                                                             : fmt::format("processing {} ({})", b.step, b.channel));
      } else {
        for (const auto& f : out->files) r.files.push_back(std::filesystem::relative(f, folder_).generic_string());
      }
    }
    if (r.error) log->error("{}", r.error->describe());
    if (!r.error) crash::point(crash::Point::result_write);  // (its files are on disk, the run has not recorded them)
    if (callbacks_.on_result) callbacks_.on_result(r);
    results_.push_back(std::move(r));
  }
}

}  // namespace lithoscan::processing
