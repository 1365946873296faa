// SPDX-License-Identifier: GPL-3.0-or-later
#include "run_processing.hpp"

#include <fmt/format.h>

#include "common.hpp"
#include "lithoscan/core/error.hpp"
#include "lithoscan/core/files.hpp"
#include "lithoscan/processing/runner/stored_run.hpp"

namespace lithoscan::cli {

const processing::StepRegistry& step_registry() {
  static const processing::StepRegistry registry = [] {
    processing::StepRegistry r;
    processing::register_processing_steps(r);
    return r;
  }();
  return registry;
}

Result<std::unique_ptr<RunProcessing>> RunProcessing::bind(const std::vector<StepSpec>& steps, const processing::StepContext& context,
                                                           bool verbose) {
  auto bindings = step_registry().bind_all(steps, context);
  if (!bindings) {
    Error e = bindings.error();
    if (e.code == Errc::not_found) e.code = Errc::invalid_argument;  // a file the plan names
    return fail(e);
  }
  std::unique_ptr<RunProcessing> p(new RunProcessing());
  p->context_ = context;
  processing::PipelineCallbacks callbacks;
  if (verbose) {
    callbacks.on_result = [](const processing::StepResult& r) {
      if (r.error) fmt::print(stderr, "lithoscan: processing {} failed: {}\n", r.step, r.error->message);
    };
  }
  p->pipeline_ = std::make_unique<processing::ProcessingPipeline>(std::move(*bindings), context.run_dir, 8, std::chrono::seconds(120),
                                                                  std::move(callbacks));
  return p;
}

Result<void> RunProcessing::feed_slice(std::uint32_t index, std::shared_ptr<const FrameSet> frames) {
  if (error_) return fail(*error_);
  auto r = pipeline_->feed(index, std::move(frames));
  if (!r) error_ = r.error();
  return r;
}

Result<void> RunProcessing::feed_sector(std::uint32_t index, std::shared_ptr<const PointSector> sector) {
  if (error_) return fail(*error_);
  auto r = pipeline_->feed_sector(index, std::move(sector));
  if (!r) error_ = r.error();
  return r;
}

Result<void> RunProcessing::refeed(std::uint32_t count, double start_um, double step_um) {
  auto r = context_.kind == "laser_scan"
               ? processing::feed_stored_sectors(*pipeline_, context_.run_dir, count)
               : processing::feed_stored_slices(*pipeline_, context_.run_dir, context_.channels.size(), count,
                                                [&](std::uint32_t k) { return start_um + step_um * k; });
  if (!r) error_ = r.error();
  return r;
}

Result<nlohmann::json> RunProcessing::conclude(bool complete) {
  if (!complete || error_) {
    pipeline_->cancel();
    pipeline_->wait();
    if (error_) return fail(*error_);
    return nlohmann::json::array();
  }
  pipeline_->finish();
  nlohmann::json list = nlohmann::json::array();
  std::optional<Error> failed;
  for (const auto& r : pipeline_->wait()) {
    nlohmann::json j{{"step", r.step}, {"channel", r.channel}, {"files", r.files}, {"seconds", r.seconds}, {"state", r.error ? "failed" : "done"}};
    if (r.error) {
      j["reason"] = {{"code", errc_name(r.error->code)}, {"message", r.error->message}};
      if (!failed) failed = r.error;
    }
    list.push_back(std::move(j));
  }
  if (failed) return fail(*failed);
  return list;
}

void print_results(const nlohmann::json& results, const std::filesystem::path& folder) {
  for (const auto& r : results) {
    const std::string channel = r.value("channel", std::string());
    fmt::print("  {}{} ({:.2f} s):\n", r.value("step", std::string()), channel.empty() ? "" : " (" + channel + ")", r.value("seconds", 0.0));
    for (const auto& f : r.value("files", std::vector<std::string>{})) fmt::print("    {}\n", (folder / f).string());
  }
}

int report_processing(const Result<nlohmann::json>& results, const std::filesystem::path& folder, bool print, bool run_failed) {
  if (!results) {
    fmt::print(stderr, "lithoscan: processing: {}\n", results.error().message);
    return run_failed ? kExitOk : kExitFailure;
  }
  if (print && !results->empty()) {
    fmt::print("Processing:\n");
    print_results(*results, folder);
  }
  return kExitOk;
}

Result<ConfigNode> resumed_plan(const std::filesystem::path& folder) {
  const auto file = folder / "run.json";
  auto text = read_file(file);
  if (!text) return fail(Errc::not_found, "{}: nothing to resume (no run.json; give --plan)", folder.string());
  auto doc = parse_config(*text, file.string());
  if (!doc) return fail(doc.error());
  return doc->child("plan");
}

std::string resumed_run_id(const std::filesystem::path& folder) {
  auto text = read_file(folder / "run.json");
  if (!text) return {};
  auto doc = parse_config(*text, "run.json");
  if (!doc) return {};
  return doc->get_or<std::string>("run_id", "").value_or("");
}

}  // namespace lithoscan::cli
