// SPDX-License-Identifier: GPL-3.0-or-later
// The run document stream (after Bluesky's event model): one `start`, one `descriptor` per stream, one
// `event` per stored slice (published only after the slice is durable), `progress` documents from
// processing, and one `stop` with the exit status. Each document has a run-wide sequence number, so a
// client that saw document n can resume from n + 1 (the daemon's event stream does exactly that).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

#include "lithoscan/core/frame.hpp"
#include "lithoscan/core/geometry.hpp"

namespace lithoscan::acquisition {

enum class DocumentKind { start, descriptor, event, progress, result, stop };
std::string_view document_kind_name(DocumentKind k) noexcept;

struct RunDocument {
  DocumentKind kind = DocumentKind::event;
  std::uint64_t seq = 0;          // 1, 2, 3 ... within the run
  nlohmann::json body;            // the serialisable document
  // For in-process consumers of `event` documents: the slice's frames (not serialised).
  std::shared_ptr<const FrameSet> frames;
  // For in-process consumers of a laser scan's `event` documents: the stored sector (not serialised).
  std::shared_ptr<const PointSector> sector;

  [[nodiscard]] nlohmann::json to_json() const;  // {"kind": ..., "seq": ..., "doc": body}
};

// Called for every document. `start`, `descriptor` and `stop` come from the thread that called
// AcquisitionEngine::run; `event` documents from the engine's writer thread, one at a time and in
// order. A callback must be quick: hand heavy work to your own bounded queue.
using DocumentCallback = std::function<void(const RunDocument&)>;

}  // namespace lithoscan::acquisition
