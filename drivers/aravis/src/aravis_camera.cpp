// SPDX-License-Identifier: GPL-3.0-or-later
// AravisCamera: the Aravis calls behind hal::Camera. Every Aravis error (GError) is converted here,
// once, into an Error that names the device and the operation.
#include "lithoscan/drivers/aravis/aravis_camera.hpp"

#include <arpa/inet.h>
#include <ifaddrs.h>
#include <netinet/in.h>
#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <thread>

#include <arv.h>
#include <fmt/format.h>

#include "lithoscan/core/log.hpp"

namespace lithoscan::drivers::aravis {

using Clock = std::chrono::steady_clock;
using hal::PropertyValue;

// The stream and its buffers, shared with every Frame that wraps one of them: a Frame released after
// the stream stopped (or the camera reconnected) frees its buffer instead of queueing it.
struct StreamPool {
  ArvStream* stream = nullptr;  // owned reference
  ArvCamera* camera = nullptr;  // owned reference: the device outlives every frame of its stream
  std::mutex mutex;
  bool accepting = true;
  std::string pixel_format;

  StreamPool(ArvStream* s, ArvCamera* c) : stream(s), camera(c) { g_object_ref(camera); }
  StreamPool(const StreamPool&) = delete;
  StreamPool& operator=(const StreamPool&) = delete;
  ~StreamPool() {
    g_object_unref(stream);  // joins the stream thread, frees the buffers it still queues
    g_object_unref(camera);
  }

  void give_back(ArvBuffer* buffer) {
    std::lock_guard lock(mutex);
    if (accepting) {
      arv_stream_push_buffer(stream, buffer);
    } else {
      g_object_unref(buffer);
    }
  }
};

namespace {

auto logger() { return log::get("drivers.aravis"); }

Errc map_error(const GError* e) {
  if (e->domain == ARV_DEVICE_ERROR) {
    switch (e->code) {
      case ARV_DEVICE_ERROR_NOT_FOUND: return Errc::not_found;
      case ARV_DEVICE_ERROR_TIMEOUT: return Errc::timeout;
      case ARV_DEVICE_ERROR_NOT_CONNECTED:
      case ARV_DEVICE_ERROR_TRANSFER_ERROR: return Errc::disconnected;
      case ARV_DEVICE_ERROR_WRONG_FEATURE:
      case ARV_DEVICE_ERROR_FEATURE_NOT_FOUND: return Errc::not_supported;
      case ARV_DEVICE_ERROR_NOT_CONTROLLER: return Errc::busy;
      case ARV_DEVICE_ERROR_INVALID_PARAMETER:
      case ARV_DEVICE_ERROR_PROTOCOL_ERROR_INVALID_PARAMETER: return Errc::invalid_argument;
      default: return Errc::hardware_fault;
    }
  }
  if (e->domain == ARV_GC_ERROR) {
    switch (e->code) {
      case ARV_GC_ERROR_OUT_OF_RANGE:
      case ARV_GC_ERROR_ENUM_ENTRY_NOT_FOUND: return Errc::invalid_argument;
      case ARV_GC_ERROR_READ_ONLY: return Errc::read_only;
      case ARV_GC_ERROR_NODE_NOT_FOUND:
      case ARV_GC_ERROR_PROPERTY_NOT_DEFINED: return Errc::not_supported;
      default: return Errc::hardware_fault;
    }
  }
  return Errc::hardware_fault;
}

// Converts and frees `e` (when set): "<device>: <what>: <Aravis message>".
Result<void> gcheck(GError*& e, std::string_view device, std::string_view what) {
  if (e == nullptr) return {};
  Error out{map_error(e), fmt::format("{}: {}: {}", device, what, e->message)};
  g_clear_error(&e);
  return fail(std::move(out));
}

// A stream buffer whose pages are in memory before the camera first fills it. Left to the first fill,
// the page faults land on the stream thread (Aravis's fake camera: a quarter of its time at 2048 x 2048
// Mono16, which made it miss frame periods), and the first pass through the buffers is slower than
// the rest. Buffers of 2 MiB or more are rounded up to whole 2 MiB and asked for huge pages (512 times
// fewer faults and TLB entries for the fill and for the writer's copy); smaller ones take whole pages.
// Falls back to Aravis's own allocation when the mapping fails.
struct BufferMapping {
  void* data;
  std::size_t bytes;
};

ArvBuffer* new_resident_buffer(std::size_t payload) {
  constexpr std::size_t huge = std::size_t{2} << 20;
  const auto page = static_cast<std::size_t>(::sysconf(_SC_PAGESIZE));
  const std::size_t unit = payload >= huge ? huge : page;
  const std::size_t bytes = (std::max<std::size_t>(payload, 1) + unit - 1) / unit * unit;
  void* data = ::mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (data == MAP_FAILED) return arv_buffer_new_allocate(payload);
  if (unit == huge) (void)::madvise(data, bytes, MADV_HUGEPAGE);
#ifdef MADV_POPULATE_WRITE
  if (::madvise(data, bytes, MADV_POPULATE_WRITE) != 0)
#endif
    std::memset(data, 0, bytes);
  return arv_buffer_new_full(payload, data, new BufferMapping{data, bytes}, [](gpointer p) {
    auto* m = static_cast<BufferMapping*>(p);
    ::munmap(m->data, m->bytes);
    delete m;
  });
}

// A GLib array of strings (transfer container) as a vector.
std::vector<std::string> take_strings(const char** list, guint n) {
  std::vector<std::string> out;
  for (guint i = 0; i < n && list != nullptr; ++i) out.emplace_back(list[i]);
  g_free(static_cast<void*>(list));
  return out;
}

std::string_view buffer_status_name(ArvBufferStatus s) {
  switch (s) {
    case ARV_BUFFER_STATUS_SUCCESS: return "success";
    case ARV_BUFFER_STATUS_CLEARED: return "cleared";
    case ARV_BUFFER_STATUS_TIMEOUT: return "timeout before all packets arrived";
    case ARV_BUFFER_STATUS_MISSING_PACKETS: return "missing packets";
    case ARV_BUFFER_STATUS_WRONG_PACKET_ID: return "wrong packet id";
    case ARV_BUFFER_STATUS_SIZE_MISMATCH: return "image larger than the buffer";
    case ARV_BUFFER_STATUS_FILLING: return "still filling";
    case ARV_BUFFER_STATUS_ABORTED: return "aborted";
    default: return "unknown";
  }
}

// The local IPv4 address on the subnet of `device` (so a GigE camera is reached by unicast).
Result<std::string> local_address_for(const std::string& device) {
  in_addr target{};
  if (inet_pton(AF_INET, device.c_str(), &target) != 1) {
    return fail(Errc::invalid_argument, "'{}' is not an IPv4 address", device);
  }
  ifaddrs* list = nullptr;
  if (getifaddrs(&list) != 0) return fail(Errc::io_error, "cannot list the network interfaces: {}", std::strerror(errno));
  std::string found;
  for (ifaddrs* i = list; i != nullptr && found.empty(); i = i->ifa_next) {
    if (i->ifa_addr == nullptr || i->ifa_netmask == nullptr || i->ifa_addr->sa_family != AF_INET) continue;
    in_addr a{}, m{};
    std::memcpy(&a, &reinterpret_cast<const sockaddr_in*>(i->ifa_addr)->sin_addr, sizeof a);
    std::memcpy(&m, &reinterpret_cast<const sockaddr_in*>(i->ifa_netmask)->sin_addr, sizeof m);
    if ((a.s_addr & m.s_addr) == (target.s_addr & m.s_addr)) {
      std::array<char, INET_ADDRSTRLEN> text{};
      inet_ntop(AF_INET, &a, text.data(), text.size());
      found = text.data();
    }
  }
  freeifaddrs(list);
  if (found.empty()) return fail(Errc::not_found, "no local network interface on the subnet of {}", device);
  return found;
}

// Adds a stream's statistics (and, for GigE Vision, its packet counters) to `c`.
void add_statistics(ArvStream* stream, hal::CameraStreamCounters& c) {
  guint64 completed = 0, failures = 0, underruns = 0;
  arv_stream_get_statistics(stream, &completed, &failures, &underruns);
  c.completed += completed;
  c.failures += failures;
  c.underruns += underruns;
  for (guint i = 0; i < arv_stream_get_n_infos(stream); ++i) {
    if (arv_stream_get_info_type(stream, i) != G_TYPE_UINT64) continue;
    const std::string_view info = arv_stream_get_info_name(stream, i);
    if (info == "n_missing_packets") c.missing_packets += arv_stream_get_info_uint64(stream, i);
    if (info == "n_resent_packets") c.resent_packets += arv_stream_get_info_uint64(stream, i);
  }
}

PropertyValue pv(std::int64_t v) { return PropertyValue{v}; }
PropertyValue pv(const char* v) { return PropertyValue{std::string(v)}; }

}  // namespace

Result<void> select_interfaces(const std::vector<std::string>& interfaces) {
  std::vector<std::string> known;
  for (unsigned i = 0; i < arv_get_n_interfaces(); ++i) known.emplace_back(arv_get_interface_id(i));
  for (const auto& want : interfaces) {
    if (std::find(known.begin(), known.end(), want) == known.end()) {
      std::string names;
      for (const auto& k : known) names += (names.empty() ? "" : ", ") + k;
      return fail(Errc::invalid_argument, "unknown Aravis interface '{}' (known: {})", want, names);
    }
  }
  for (const auto& k : known) {
    if (std::find(interfaces.begin(), interfaces.end(), k) != interfaces.end()) {
      arv_enable_interface(k.c_str());
    } else {
      arv_disable_interface(k.c_str());
    }
  }
  return {};
}

AravisCamera::AravisCamera(std::string name, AravisOptions options)
    : hal::Camera(std::move(name), "aravis"), options_(std::move(options)) {
  auto id = hal::text_property("device_id", options_.device_id, "Aravis device id (Fake_1, gige:ADDRESS, or an id)");
  id.read_only = true;
  add_property(std::move(id));
  auto model = hal::text_property("model", "", "Vendor and model reported by the device");
  model.read_only = true;
  add_property(std::move(model));
}

AravisCamera::~AravisCamera() {
  std::lock_guard lock(mutex_);
  stop_locked();
  close_device();
}

ArvCamera* AravisCamera::native_handle() const noexcept {
  std::lock_guard lock(mutex_);
  return camera_;
}

void AravisCamera::on_control_lost(void* /*device*/, void* self) {
  // Aravis's heartbeat thread: only flip the flag; next_frame reports it.
  auto* camera = static_cast<AravisCamera*>(self);
  camera->lost_ = true;
  logger()->warn("{}: the camera's control channel was lost", camera->name());
}

Result<void> AravisCamera::open_device() {
  GError* e = nullptr;
  ArvDevice* device = nullptr;
  const std::string& id = options_.device_id;
  if (id.starts_with("gige:")) {
    std::string address = id.substr(5);
    std::string local;
    if (const auto at = address.find('@'); at != std::string::npos) {
      local = address.substr(at + 1);
      address.resize(at);
    } else {
      auto l = local_address_for(address);
      if (!l) return fail(l.error().with_context(fmt::format("{}: open {}", name(), id)));
      local = *l;
    }
    GInetAddress* device_address = g_inet_address_new_from_string(address.c_str());
    GInetAddress* local_address = g_inet_address_new_from_string(local.c_str());
    if (device_address == nullptr || local_address == nullptr) {
      if (device_address) g_object_unref(device_address);
      if (local_address) g_object_unref(local_address);
      return fail(Errc::invalid_argument, "{}: device_id {}: expected gige:ADDRESS or gige:ADDRESS@LOCAL_ADDRESS", name(), id);
    }
    device = arv_gv_device_new(local_address, device_address, &e);
    g_object_unref(device_address);
    g_object_unref(local_address);
  } else if (id.starts_with("Fake_")) {
    // Straight to the in-process Fake interface: no other interface (and no discovery) is involved.
    ArvInterface* fake = arv_fake_interface_get_instance();
    arv_interface_update_device_list(fake);
    device = arv_interface_open_device(fake, id.c_str(), &e);
  } else {
    device = arv_open_device(id.c_str(), &e);
  }
  if (device == nullptr) {
    if (e == nullptr) return fail(Errc::not_found, "{}: open {}: no such camera", name(), id);
    return gcheck(e, name(), fmt::format("open {}", id));
  }
  ArvCamera* camera = arv_camera_new_with_device(device, &e);
  g_object_unref(device);
  if (camera == nullptr) return gcheck(e, name(), fmt::format("open {}", id));
  camera_ = camera;
  lost_ = false;
  ArvDevice* dev = arv_camera_get_device(camera_);
  control_lost_handler_ = g_signal_connect_data(dev, "control-lost", reinterpret_cast<GCallback>(&AravisCamera::on_control_lost),
                                                this, nullptr, static_cast<GConnectFlags>(0));
  if (g_type_is_a(G_TYPE_FROM_INSTANCE(dev), arv_fake_device_get_type()) && options_.fake_trigger_hz > 0) {
    arv_fake_camera_set_trigger_frequency(arv_fake_device_get_fake_camera(reinterpret_cast<ArvFakeDevice*>(dev)),
                                          options_.fake_trigger_hz);
  }
  const char* vendor = arv_camera_get_vendor_name(camera_, nullptr);
  const char* model = arv_camera_get_model_name(camera_, nullptr);
  update_value("model", fmt::format("{} {}", vendor ? vendor : "?", model ? model : "?"));
  logger()->info("{}: opened {} ({} {})", name(), id, vendor ? vendor : "?", model ? model : "?");
  return {};
}

void AravisCamera::close_device() {
  if (camera_ == nullptr) return;
  if (control_lost_handler_ != 0) {
    g_signal_handler_disconnect(arv_camera_get_device(camera_), control_lost_handler_);
    control_lost_handler_ = 0;
  }
  g_object_unref(camera_);
  camera_ = nullptr;
}

Result<void> AravisCamera::read_capabilities() {
  GError* e = nullptr;
  gint sw = 0, sh = 0;
  arv_camera_get_sensor_size(camera_, &sw, &sh, &e);
  LITHOSCAN_TRY(gcheck(e, name(), "read the sensor size"));
  report_value("sensor_width", pv(sw));
  report_value("sensor_height", pv(sh));
  LITHOSCAN_TRY(refine_limits("roi_x", 0, sw - 1));
  LITHOSCAN_TRY(refine_limits("roi_y", 0, sh - 1));
  gint wmin = 1, wmax = sw, hmin = 1, hmax = sh;
  arv_camera_get_width_bounds(camera_, &wmin, &wmax, &e);
  LITHOSCAN_TRY(gcheck(e, name(), "read the width limits"));
  arv_camera_get_height_bounds(camera_, &hmin, &hmax, &e);
  LITHOSCAN_TRY(gcheck(e, name(), "read the height limits"));
  LITHOSCAN_TRY(refine_limits("roi_width", wmin, std::max(wmax, sw)));
  LITHOSCAN_TRY(refine_limits("roi_height", hmin, std::max(hmax, sh)));

  std::vector<PropertyValue> binnings{pv(std::int64_t{1})};
  if (arv_camera_is_binning_available(camera_, nullptr)) {
    gint bmin = 1, bmax = 1;
    arv_camera_get_x_binning_bounds(camera_, &bmin, &bmax, &e);
    LITHOSCAN_TRY(gcheck(e, name(), "read the binning limits"));
    binnings.clear();
    for (std::int64_t b = 1; b <= 16; b *= 2) {
      if (b >= bmin && b <= bmax) binnings.push_back(pv(b));
    }
  }
  LITHOSCAN_TRY(refine_allowed("binning", binnings));

  guint n = 0;
  const char** format_list = arv_camera_dup_available_pixel_formats_as_strings(camera_, &n, &e);
  const auto formats = take_strings(format_list, n);
  LITHOSCAN_TRY(gcheck(e, name(), "list the pixel formats"));
  std::vector<PropertyValue> usable;
  for (const char* f : {"Mono8", "Mono16"}) {
    if (std::find(formats.begin(), formats.end(), f) != formats.end()) usable.push_back(pv(f));
  }
  LITHOSCAN_TRY(refine_allowed("pixel_format", usable));

  double lo = 0, hi = 0;
  if (arv_camera_is_exposure_time_available(camera_, nullptr)) {
    arv_camera_get_exposure_time_bounds(camera_, &lo, &hi, &e);
    LITHOSCAN_TRY(gcheck(e, name(), "read the exposure limits"));
    LITHOSCAN_TRY(refine_limits("exposure_us", lo, hi));
  }
  if (arv_camera_is_gain_available(camera_, nullptr)) {
    arv_camera_get_gain_bounds(camera_, &lo, &hi, &e);
    LITHOSCAN_TRY(gcheck(e, name(), "read the gain limits"));
    LITHOSCAN_TRY(refine_limits("gain", lo, hi));
  }
  if (arv_camera_is_frame_rate_available(camera_, nullptr)) {
    arv_camera_get_frame_rate_bounds(camera_, &lo, &hi, &e);
    LITHOSCAN_TRY(gcheck(e, name(), "read the frame rate limits"));
    LITHOSCAN_TRY(refine_limits("frame_rate_hz", lo, hi));
  }
  std::vector<PropertyValue> triggers{pv("free_run")};
  if (arv_camera_is_software_trigger_supported(camera_, nullptr)) triggers.push_back(pv("software"));
  const char** source_list = arv_camera_dup_available_trigger_sources(camera_, &n, nullptr);
  const auto sources = take_strings(source_list, n);
  if (std::any_of(sources.begin(), sources.end(), [](const std::string& s) { return s.starts_with("Line"); })) {
    triggers.push_back(pv("hardware"));
  }
  LITHOSCAN_TRY(refine_allowed("trigger", triggers));
  return {};
}

Result<void> AravisCamera::apply_trigger(const std::string& mode, const std::string& line) {
  GError* e = nullptr;
  if (mode == "free_run") {
    arv_camera_clear_triggers(camera_, &e);
  } else if (mode == "software") {
    arv_camera_set_trigger(camera_, "Software", &e);
  } else {
    arv_camera_set_trigger(camera_, line.c_str(), &e);
  }
  return gcheck(e, name(), fmt::format("set trigger {}", mode));
}

Result<void> AravisCamera::apply(std::string_view property, const PropertyValue& v) {
  GError* e = nullptr;
  const std::string what = fmt::format("set {} = {}", property, hal::to_string(v));
  if (property == "roi_x" || property == "roi_y" || property == "roi_width" || property == "roi_height") {
    auto get = [&](std::string_view p) { return static_cast<gint>(hal::as_integer(p == property ? v : value(p))); };
    const gint x = get("roi_x"), y = get("roi_y"), w = get("roi_width"), h = get("roi_height");
    const std::int64_t b = binning();
    if ((x + w) * b > sensor_width() || (y + h) * b > sensor_height()) {
      return fail(Errc::invalid_argument,
                  "{}: region of interest {}x{} at ({}, {}) with binning {} leaves the sensor ({}x{} px)", name(), w, h, x, y,
                  b, sensor_width(), sensor_height());
    }
    arv_camera_set_region(camera_, x, y, w, h, &e);
  } else if (property == "binning") {
    const auto b = static_cast<gint>(hal::as_integer(v));
    if ((roi_x() + roi_width()) * b > sensor_width() || (roi_y() + roi_height()) * b > sensor_height()) {
      return fail(Errc::invalid_argument, "{}: binning {} does not fit the region of interest {}x{} at ({}, {}) on the sensor ({}x{} px)",
                  name(), b, roi_width(), roi_height(), roi_x(), roi_y(), sensor_width(), sensor_height());
    }
    if (arv_camera_is_binning_available(camera_, nullptr)) arv_camera_set_binning(camera_, b, b, &e);
  } else if (property == "pixel_format") {
    arv_camera_set_pixel_format_from_string(camera_, hal::as_text(v).c_str(), &e);
  } else if (property == "exposure_us") {
    if (arv_camera_is_exposure_time_available(camera_, nullptr)) arv_camera_set_exposure_time(camera_, hal::as_real(v), &e);
  } else if (property == "gain") {
    if (arv_camera_is_gain_available(camera_, nullptr)) arv_camera_set_gain(camera_, hal::as_real(v), &e);
  } else if (property == "frame_rate_hz") {
    if (arv_camera_is_frame_rate_available(camera_, nullptr)) {
      arv_camera_set_frame_rate(camera_, hal::as_real(v), &e);
      LITHOSCAN_TRY(gcheck(e, name(), what));
      // Some cameras turn the frame trigger off with the frame rate: set it again.
      return apply_trigger(trigger_mode(), hal::as_text(value("trigger_line")));
    }
  } else if (property == "trigger") {
    return apply_trigger(hal::as_text(v), hal::as_text(value("trigger_line")));
  } else if (property == "trigger_line") {
    if (trigger_mode() == "hardware") return apply_trigger("hardware", hal::as_text(v));
  }
  return gcheck(e, name(), what);
}

Result<void> AravisCamera::apply_all() {
  GError* e = nullptr;
  arv_camera_set_acquisition_mode(camera_, ARV_ACQUISITION_MODE_CONTINUOUS, &e);
  LITHOSCAN_TRY(gcheck(e, name(), "set continuous acquisition"));
  // Binning first (it changes the ROI limits), then the ROI as one region, then the rest.
  for (const char* p : {"binning", "pixel_format", "roi_width", "exposure_us", "gain", "frame_rate_hz", "trigger"}) {
    LITHOSCAN_TRY(apply(p, value(p)));
  }
  return {};
}

Result<void> AravisCamera::on_initialize() {
  std::lock_guard lock(mutex_);
  LITHOSCAN_TRY(open_device());
  if (auto r = read_capabilities(); !r) {
    close_device();
    return r;
  }
  if (auto r = apply_all(); !r) {
    close_device();
    return r;
  }
  return {};
}

Result<void> AravisCamera::on_shutdown() {
  std::lock_guard lock(mutex_);
  want_streaming_ = false;
  stop_locked();
  close_device();
  return {};
}

Result<void> AravisCamera::on_set(const hal::PropertySpec& spec, const PropertyValue& v) {
  std::lock_guard lock(mutex_);
  if (camera_ == nullptr) return fail(Errc::disconnected, "{}: the camera is not open", name());
  if (pool_ && is_stream_layout_property(spec.name)) {
    return fail(Errc::busy, "{}: {} cannot change while the stream runs (stop it first)", name(), spec.name);
  }
  return apply(spec.name, v);
}

Result<void> AravisCamera::start_stream() {
  std::lock_guard lock(mutex_);
  want_streaming_ = true;
  return start_locked();
}

Result<void> AravisCamera::start_locked() {
  if (pool_) return {};
  if (camera_ == nullptr) return fail(Errc::not_initialized, "{}: start stream: the camera is not open", name());
  if (lost_) return fail(Errc::disconnected, "{}: start stream: the camera's control channel is lost", name());
  GError* e = nullptr;
  const guint payload = arv_camera_get_payload(camera_, &e);
  LITHOSCAN_TRY(gcheck(e, name(), "read the payload size"));
  ArvStream* stream = arv_camera_create_stream(camera_, nullptr, nullptr, &e);
  if (stream == nullptr) return gcheck(e, name(), "create the stream");
  auto pool = std::make_shared<StreamPool>(stream, camera_);
  pool->pixel_format = hal::as_text(value("pixel_format"));
  for (std::uint32_t i = 0; i < std::max<std::uint32_t>(2, options_.buffers); ++i) {
    arv_stream_push_buffer(stream, new_resident_buffer(payload));
  }
  arv_camera_start_acquisition(camera_, &e);
  LITHOSCAN_TRY(gcheck(e, name(), "start acquisition"));
  pool_ = std::move(pool);
  logger()->debug("{}: streaming, {} buffers of {} bytes, trigger {}", name(), options_.buffers, payload, trigger_mode());
  return {};
}

void AravisCamera::retire_pool_locked() {
  if (!pool_) return;
  add_statistics(pool_->stream, base_);
  {
    std::lock_guard lock(pool_->mutex);
    pool_->accepting = false;
  }
  pool_.reset();
}

void AravisCamera::stop_locked() {
  if (!pool_) return;
  if (camera_ != nullptr && !lost_) {
    GError* e = nullptr;
    arv_camera_stop_acquisition(camera_, &e);
    if (auto r = gcheck(e, name(), "stop acquisition"); !r) logger()->warn("{}", r.error().message);
  }
  retire_pool_locked();
}

Result<void> AravisCamera::stop_stream() {
  std::lock_guard lock(mutex_);
  want_streaming_ = false;
  stop_locked();
  return {};
}

bool AravisCamera::streaming() const {
  std::lock_guard lock(mutex_);
  return pool_ != nullptr;
}

Result<void> AravisCamera::trigger() {
  std::lock_guard lock(mutex_);
  if (trigger_mode() != "software") {
    return fail(Errc::invalid_argument, "{}: trigger: the camera is in trigger mode {}, not software", name(), trigger_mode());
  }
  if (!pool_) return fail(Errc::not_initialized, "{}: trigger: the stream is not running", name());
  if (lost_) return fail(Errc::disconnected, "{}: trigger: the camera's control channel is lost", name());
  GError* e = nullptr;
  arv_camera_software_trigger(camera_, &e);
  return gcheck(e, name(), "software trigger");
}

std::size_t AravisCamera::discard_pending() {
  std::shared_ptr<StreamPool> pool;
  {
    std::lock_guard lock(mutex_);
    pool = pool_;
  }
  if (!pool) return 0;
  std::size_t n = 0;
  while (ArvBuffer* b = arv_stream_try_pop_buffer(pool->stream)) {
    pool->give_back(b);
    ++n;
  }
  return n;
}

Result<Frame> AravisCamera::to_frame(ArvBuffer* buffer, const std::shared_ptr<StreamPool>& pool) {
  std::size_t size = 0;
  const auto* data = static_cast<const std::byte*>(arv_buffer_get_image_data(buffer, &size));
  const gint w = arv_buffer_get_image_width(buffer);
  const gint h = arv_buffer_get_image_height(buffer);
  const ArvPixelFormat format = arv_buffer_get_image_pixel_format(buffer);
  gint pad_x = 0, pad_y = 0;
  arv_buffer_get_image_padding(buffer, &pad_x, &pad_y);
  const guint64 frame_id = arv_buffer_get_frame_id(buffer);
  const guint64 system_ns = arv_buffer_get_system_timestamp(buffer);

  PixelType type = PixelType::u8;
  std::uint8_t bits = 8;
  switch (format) {
    case ARV_PIXEL_FORMAT_MONO_8: break;
    case ARV_PIXEL_FORMAT_MONO_10: type = PixelType::u16; bits = 10; break;
    case ARV_PIXEL_FORMAT_MONO_12: type = PixelType::u16; bits = 12; break;
    case ARV_PIXEL_FORMAT_MONO_16: type = PixelType::u16; bits = 16; break;
    default:
      pool->give_back(buffer);
      return fail(Errc::not_supported, "{}: frame {}: pixel format 0x{:08x} is not Mono8/Mono10/Mono12/Mono16", name(),
                  frame_id, static_cast<std::uint32_t>(format));
  }
  if (w <= 0 || h <= 0 || data == nullptr) {
    pool->give_back(buffer);
    return fail(Errc::corrupted_data, "{}: frame {} has no image ({}x{})", name(), frame_id, w, h);
  }
  const std::size_t row = static_cast<std::size_t>(w) * bytes_per_pixel(type);
  const std::size_t stride = row + static_cast<std::size_t>(std::max(0, pad_x));
  const std::size_t needed = stride * static_cast<std::size_t>(h - 1) + row;
  if (size < needed) {
    pool->give_back(buffer);
    return fail(Errc::corrupted_data, "{}: frame {} holds {} bytes, expected {} for {}x{}", name(), frame_id, size, needed, w, h);
  }
  Frame frame;
  if (stride == row) {
    auto keep = std::shared_ptr<void>(static_cast<void*>(buffer), [pool](void* b) { pool->give_back(static_cast<ArvBuffer*>(b)); });
    frame = Frame::wrap(static_cast<std::uint32_t>(w), static_cast<std::uint32_t>(h), type, const_cast<std::byte*>(data),
                        row * static_cast<std::size_t>(h), std::move(keep));
  } else {  // padded rows: copy them out, give the buffer back at once
    frame = Frame::allocate(static_cast<std::uint32_t>(w), static_cast<std::uint32_t>(h), type);
    auto out = frame.mutable_data();
    for (gint y = 0; y < h; ++y) std::memcpy(out.data() + static_cast<std::size_t>(y) * row, data + static_cast<std::size_t>(y) * stride, row);
    pool->give_back(buffer);
    copied_.fetch_add(1);
  }
  frame.significant_bits = bits;
  frame.sequence = frame_id;
  frame.timestamp = system_ns > 0 ? std::chrono::system_clock::time_point(std::chrono::duration_cast<std::chrono::system_clock::duration>(
                                        std::chrono::nanoseconds(system_ns)))
                                  : std::chrono::system_clock::now();
  frame.pixel_size_x_um = frame.pixel_size_y_um = pixel_pitch_um() * static_cast<double>(binning());
  delivered_.fetch_add(1);
  return frame;
}

Result<Frame> AravisCamera::next_frame(Clock::time_point deadline) {
  std::shared_ptr<StreamPool> pool;
  {
    std::lock_guard lock(mutex_);
    pool = pool_;
  }
  if (!pool) return fail(Errc::not_initialized, "{}: next frame: the stream is not running", name());
  const auto started = Clock::now();
  while (true) {
    if (lost_) {
      note_error();
      return fail(Errc::disconnected, "{}: next frame: the camera went away (control channel lost)", name());
    }
    const auto now = Clock::now();
    if (now >= deadline) {
      timeouts_.fetch_add(1);
      note_error();
      const auto c = stream_counters();
      return fail(Errc::timeout, "{}: next frame: none arrived within {} ms (trigger {}; stream: {} completed, {} failed, {} underruns)",
                  name(), std::chrono::duration_cast<std::chrono::milliseconds>(now - started).count(), trigger_mode(),
                  c.completed, c.failures, c.underruns);
    }
    const auto slice = std::min<Clock::duration>(deadline - now, std::chrono::milliseconds(50));
    const auto us = std::max<std::int64_t>(1, std::chrono::duration_cast<std::chrono::microseconds>(slice).count());
    ArvBuffer* buffer = arv_stream_timeout_pop_buffer(pool->stream, static_cast<guint64>(us));
    if (buffer == nullptr) continue;
    const ArvBufferStatus status = arv_buffer_get_status(buffer);
    if (status != ARV_BUFFER_STATUS_SUCCESS) {
      const guint64 id = arv_buffer_get_frame_id(buffer);
      pool->give_back(buffer);
      note_error();
      return fail(Errc::corrupted_data, "{}: next frame: frame {} arrived damaged ({})", name(), id, buffer_status_name(status));
    }
    return to_frame(buffer, pool);
  }
}

Result<void> AravisCamera::reconnect(Clock::time_point deadline) {
  std::lock_guard lock(mutex_);
  const bool restart = want_streaming_.load();
  stop_locked();
  close_device();
  Error last{Errc::disconnected, fmt::format("{}: reconnect: no attempt made", name())};
  for (std::uint32_t attempt = 1; attempt <= std::max<std::uint32_t>(1, options_.reconnect_attempts); ++attempt) {
    if (attempt > 1) {
      const auto wake = std::min(deadline, Clock::now() + options_.reconnect_interval);
      std::this_thread::sleep_until(wake);
    }
    if (Clock::now() >= deadline && attempt > 1) break;
    auto opened = open_device();
    if (opened) {
      auto applied = apply_all();
      if (applied && restart) applied = start_locked();
      if (applied) {
        reconnects_.fetch_add(1);
        logger()->info("{}: reconnected to {} (attempt {})", name(), options_.device_id, attempt);
        return {};
      }
      last = applied.error();
      stop_locked();
      close_device();
    } else {
      last = opened.error();
    }
    logger()->warn("{}: reconnect attempt {} failed: {}", name(), attempt, last.message);
  }
  note_error();
  return fail(Errc::disconnected, "{}: reconnect to {} failed after {} attempts: {}", name(), options_.device_id,
              options_.reconnect_attempts, last.message);
}

hal::CameraStreamCounters AravisCamera::stream_counters() const {
  hal::CameraStreamCounters c;
  std::shared_ptr<StreamPool> pool;
  {
    std::lock_guard lock(mutex_);
    c = base_;
    pool = pool_;
  }
  if (pool) add_statistics(pool->stream, c);
  c.timeouts = timeouts_.load();
  c.delivered = delivered_.load();
  c.copied = copied_.load();
  c.reconnects = reconnects_.load();
  return c;
}

}  // namespace lithoscan::drivers::aravis
