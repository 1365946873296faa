// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/daemon/api.hpp"

#include <fcntl.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <charconv>
#include <map>
#include <mutex>

#include <httplib.h>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/log.hpp"
#include "lithoscan/formats/mesh_preview.hpp"
#include "lithoscan/core/text.hpp"
#include "connection_pool.hpp"
#include "console.hpp"

namespace lithoscan::daemon {
namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

namespace {

const char* kJson = "application/json";

// Request latency per route, as a Prometheus histogram.
class LatencyMetrics {
 public:
  static constexpr std::array<double, 12> kBuckets{0.0005, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0};
  void observe(const std::string& route, int status, double seconds) {
    std::lock_guard lock(mutex_);
    auto& h = routes_[route];
    for (std::size_t i = 0; i < kBuckets.size(); ++i) {
      if (seconds <= kBuckets[i]) ++h.buckets[i];
    }
    ++h.count;
    h.sum += seconds;
    ++statuses_[{route, status / 100}];
  }
  std::string text() const {
    std::lock_guard lock(mutex_);
    std::string out =
        "# HELP lithoscan_http_request_duration_seconds Time from a request's arrival to its response (event streams "
        "excluded).\n# TYPE lithoscan_http_request_duration_seconds histogram\n";
    for (const auto& [route, h] : routes_) {
      for (std::size_t i = 0; i < kBuckets.size(); ++i) {
        out += fmt::format("lithoscan_http_request_duration_seconds_bucket{{route=\"{}\",le=\"{}\"}} {}\n", route, kBuckets[i], h.buckets[i]);
      }
      out += fmt::format("lithoscan_http_request_duration_seconds_bucket{{route=\"{}\",le=\"+Inf\"}} {}\n", route, h.count);
      out += fmt::format("lithoscan_http_request_duration_seconds_sum{{route=\"{}\"}} {}\n", route, h.sum);
      out += fmt::format("lithoscan_http_request_duration_seconds_count{{route=\"{}\"}} {}\n", route, h.count);
    }
    out += "# HELP lithoscan_http_requests_total Requests answered, by route and status class.\n# TYPE lithoscan_http_requests_total counter\n";
    for (const auto& [key, n] : statuses_) {
      out += fmt::format("lithoscan_http_requests_total{{route=\"{}\",status=\"{}xx\"}} {}\n", key.first, key.second, n);
    }
    return out;
  }

 private:
  struct Histogram {
    std::array<std::uint64_t, kBuckets.size()> buckets{};
    std::uint64_t count = 0;
    double sum = 0.0;
  };
  mutable std::mutex mutex_;
  std::map<std::string, Histogram> routes_;
  std::map<std::pair<std::string, int>, std::uint64_t> statuses_;
};

// Set by the pre-routing handler and the route wrapper, read by the logger: the same worker thread
// handles a request from arrival to response.
thread_local Clock::time_point t_arrival;
thread_local const char* t_route = "unmatched";
thread_local Caller t_caller;  // who the request in progress comes from (set before routing)

// What a request needs (docs/api.md#tokens-and-roles): reading needs read; the queue and the audit log
// need admin; every other change needs operator.
AccessRole required_role(const std::string& method, const std::string& path) {
  if (path.rfind("/api/v1/audit", 0) == 0 || path.rfind("/api/v1/retention", 0) == 0 ||
      (method != "GET" && (path.rfind("/api/v1/queue", 0) == 0 || path.ends_with("/archive")))) {
    return AccessRole::admin;
  }
  return method == "GET" || method == "HEAD" ? AccessRole::read : AccessRole::operator_;
}

void send_json(httplib::Response& res, int status, const json& body) {
  res.status = status;
  res.set_content(body.dump(), kJson);
}

void send_error(httplib::Response& res, const Error& e, const json& detail = json::object()) {
  json err{{"code", errc_name(e.code)}, {"message", e.message}};
  for (auto it = detail.begin(); it != detail.end(); ++it) err[it.key()] = it.value();
  send_json(res, http_status(e.code), json{{"error", err}});
}

// Bytes shared with a cache (the live views): served from the shared buffer itself, not a copy of it.
void send_shared(httplib::Response& res, RunManager::SharedBytes bytes, const char* content_type) {
  const std::size_t size = bytes->size();
  if (size == 0) return res.set_content(std::string(), content_type);
  res.set_content_provider(size, content_type, [bytes = std::move(bytes)](std::size_t offset, std::size_t length, httplib::DataSink& sink) {
    return sink.write(bytes->data() + offset, length);
  });
}

template <class T>
void send(httplib::Response& res, const ApiResult<T>& r, int ok_status = 200) {
  if (r) send_json(res, ok_status, *r);
  else send_error(res, r.error().error, r.error().detail);
}

// A request body that must be a JSON object with only `allowed` keys (empty body = {}).
Result<json> strict_object(const std::string& body, std::initializer_list<std::string_view> allowed) {
  if (body.empty()) return json::object();
  json j;
  try {
    j = json::parse(body);
  } catch (const json::exception& e) {  // parse_error, or out_of_range for a number like 1e999 (tests/fuzz)
    return fail(Errc::parse_error, "the body is not valid JSON: {}", e.what());
  }
  if (!j.is_object()) return fail(Errc::parse_error, "the body must be a JSON object, not {}", j.type_name());
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (std::find(allowed.begin(), allowed.end(), it.key()) == allowed.end()) {
      std::string list;
      for (auto a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
      return fail(Errc::invalid_argument, "unknown field '{}' (allowed: {})", it.key(), list.empty() ? "none" : list);
    }
  }
  return j;
}

// Compares without an early exit, so the time taken does not tell how much of a token was right.
bool constant_time_equal(std::string_view a, std::string_view b) {
  if (a.size() != b.size() || b.empty()) return false;
  unsigned diff = 0;
  for (std::size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i]) ^ static_cast<unsigned char>(b[i]);
  return diff == 0;
}

std::string mime_of(const fs::path& p) {
  const auto ext = p.extension().string();
  if (ext == ".tif" || ext == ".tiff") return "image/tiff";
  if (ext == ".png") return "image/png";
  if (ext == ".json") return kJson;
  if (ext == ".jsonl") return "application/x-ndjson";
  if (ext == ".ply") return "application/octet-stream";
  if (ext == ".txt" || ext == ".md") return "text/plain; charset=utf-8";
  return "application/octet-stream";
}

// The file `rel` inside `folder`, or why not: no absolute paths, no "..", no escape through a symlink.
Result<fs::path> confined(const fs::path& folder, const std::string& rel) {
  if (rel.empty() || rel.find('\0') != std::string::npos || rel.front() == '/' || rel.find('\\') != std::string::npos) {
    return fail(Errc::invalid_argument, "'{}' is not a file of the run (give a path inside the run folder)", rel);
  }
  const fs::path p(rel);
  for (const auto& part : p) {
    if (part == ".." || part == ".") return fail(Errc::invalid_argument, "'{}': '.' and '..' are not allowed in file paths", rel);
  }
  std::error_code ec;
  const fs::path root = fs::canonical(folder, ec);
  if (ec) return fail(Errc::not_found, "the run has no folder yet");
  const fs::path target = fs::canonical(root / p, ec);
  if (ec) return fail(Errc::not_found, "no file '{}' in the run folder", rel);
  const std::string r = root.string() + "/";
  if (target.string().compare(0, r.size(), r) != 0) {
    return fail(Errc::not_found, "no file '{}' in the run folder", rel);  // a symlink pointing out
  }
  if (!fs::is_regular_file(target, ec)) return fail(Errc::not_found, "'{}' is not a file", rel);
  return target;
}

json list_files(const fs::path& folder) {
  json out = json::array();
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) return out;
  std::vector<std::pair<std::string, std::uintmax_t>> files;
  for (auto it = fs::recursive_directory_iterator(folder, fs::directory_options::skip_permission_denied, ec);
       !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    if (it->is_symlink(ec) || !it->is_regular_file(ec)) continue;  // links are never listed nor followed
    const auto rel = fs::relative(it->path(), folder, ec).generic_string();
    if (rel.find(".tmp") != std::string::npos) continue;
    files.emplace_back(rel, it->file_size(ec));
  }
  std::sort(files.begin(), files.end());
  for (const auto& [rel, size] : files) out.push_back({{"path", rel}, {"bytes", size}, {"mime", mime_of(rel)}});
  return out;
}

}  // namespace

struct ApiServer::Impl {
  RunManager& manager;
  DaemonConfig config;
  std::unique_ptr<httplib::Server> owned_server;  // an SSLServer when the configuration has tls
  httplib::Server& server;
  LatencyMetrics latency;
  ConsoleSessions sessions;
  int port = 0;
  std::vector<ApiToken> tokens;  // `tokens:` and the legacy `token:` (named "token", role admin)
  std::atomic<ConnectionPool*> pool{nullptr};  // made (and deleted) by httplib's listen()
  std::mutex streams_mutex;                    // the streams' count in the hub and per client
  std::map<std::string, std::size_t> streams_by_client;
  std::uint64_t streams_refused = 0;

  static std::unique_ptr<httplib::Server> make_server(const DaemonConfig& c) {
    if (c.tls_cert.empty()) return std::make_unique<httplib::Server>();
    return std::make_unique<httplib::SSLServer>(c.tls_cert.c_str(), c.tls_key.c_str());
  }

  Impl(RunManager& m, DaemonConfig c)
      : manager(m), config(std::move(c)), owned_server(make_server(config)), server(*owned_server), tokens(config.tokens) {
    if (!config.token.empty()) tokens.push_back(ApiToken{"token", config.token, AccessRole::admin});
  }
  [[nodiscard]] bool token_required() const { return !tokens.empty(); }
  // The token `presented` belongs to, compared with every token in constant time (no early exit).
  [[nodiscard]] std::optional<Caller> match_token(std::string_view presented) const {
    std::optional<Caller> found;
    for (const auto& t : tokens) {
      if (constant_time_equal(presented, t.token) && !found) found = Caller{t.name, t.role};
    }
    return found;
  }

  // Registers a route: the handler runs with the route's label set for the latency metrics.
  void route(const char* method, const char* pattern, const char* label, httplib::Server::Handler handler) {
    const bool audited = std::string_view(method) != "GET" && std::string_view(label) != "session";
    auto wrapped = [this, label, audited, handler = std::move(handler)](const httplib::Request& req, httplib::Response& res) {
      t_route = label;
      // Every body the API takes is JSON or YAML text, and what it keeps of one is written as JSON later.
      if (auto bad = first_invalid_utf8(req.body)) {
        return send_error(res, Error{Errc::invalid_argument, fmt::format("the request body is not UTF-8 (byte 0x{:02X} at offset {})",
                                                                         static_cast<unsigned char>(req.body[*bad]), *bad)});
      }
      if (!audited) return handler(req, res);
      // The audit log: who changed what, with the value before where there is one.
      std::string old_value;
      if (std::string_view(label) == "property_set" && req.matches.size() >= 3) {
        if (auto p = manager.property(req.matches[1], req.matches[2])) old_value = (*p)["value"].dump();
      }
      handler(req, res);
      manager.audit(t_caller.name, label, req.path, old_value, req.body, res.status);
    };
    const std::string m(method);
    if (m == "GET") server.Get(pattern, wrapped);
    else if (m == "POST") server.Post(pattern, wrapped);
    else if (m == "PUT") server.Put(pattern, wrapped);
  }

  void setup();
  void events(const httplib::Request& req, httplib::Response& res);
  void download(const httplib::Request& req, httplib::Response& res);
  void preview(const httplib::Request& req, httplib::Response& res);
  void live_events(const httplib::Request& req, httplib::Response& res);
  void console_file(const std::string& path, httplib::Response& res);
  bool open_stream(const httplib::Request& req, httplib::Response& res);
  void close_stream(const std::string& client);
  std::optional<Caller> identify(const httplib::Request& req);
  [[nodiscard]] std::string limits_metrics();
};

// The client limits and what they refused, for /metrics (docs/reliability.md#clients).
std::string ApiServer::Impl::limits_metrics() {
  std::string out;
  auto gauge = [&out](std::string_view name, std::string_view help, auto value, std::string_view type = "gauge") {
    out += fmt::format("# HELP {0} {1}\n# TYPE {0} {2}\n{0} {3}\n", name, help, type, value);
  };
  if (auto* p = pool.load()) {
    const auto c = p->counters();
    gauge("lithoscan_http_connections", "Connections being served.", c.open);
    gauge("lithoscan_http_connections_high_water", "The most connections served at once.", c.high_water);
    gauge("lithoscan_http_threads", "HTTP worker threads alive.", c.threads);
    gauge("lithoscan_http_connections_total", "Connections accepted and served.", c.served, "counter");
    gauge("lithoscan_http_connections_refused_total", "Connections answered 503: limits.max_connections reached.", c.refused, "counter");
  }
  std::uint64_t refused = 0;
  {
    std::lock_guard lock(streams_mutex);
    refused = streams_refused;
  }
  gauge("lithoscan_event_streams_refused_total", "Event streams answered 503: max_streams or max_streams_per_client reached.", refused,
        "counter");
  out += "# HELP lithoscan_limit The client limits of the configuration (limits:).\n# TYPE lithoscan_limit gauge\n";
  for (const auto& [name, value] : {std::pair<std::string_view, std::size_t>{"max_connections", config.max_connections},
                                    {"max_streams", config.max_streams},
                                    {"max_streams_per_client", config.max_streams_per_client},
                                    {"max_body_bytes", config.max_body_bytes},
                                    {"max_header_bytes", std::size_t{CPPHTTPLIB_HEADER_MAX_LENGTH}},
                                    {"max_uri_bytes", std::size_t{CPPHTTPLIB_REQUEST_URI_MAX_LENGTH}},
                                    {"request_timeout_s", config.request_timeout_s},
                                    {"keep_alive_s", config.keep_alive_s}}) {
    out += fmt::format("lithoscan_limit{{name=\"{}\"}} {}\n", name, value);
  }
  return out;
}

const std::vector<Route>& ApiServer::routes() {
  static const std::vector<Route> r{
      {"GET", "/healthz", "liveness and the instrument"},
      {"GET", "/metrics", "Prometheus metrics"},
      {"GET", "/api/v1", "API index"},
      {"GET", "/api/v1/devices", "devices and their properties"},
      {"GET", "/api/v1/devices/{device}", "one device"},
      {"GET", "/api/v1/devices/{device}/properties/{property}", "one property"},
      {"PUT", "/api/v1/devices/{device}/properties/{property}", "set a property (validated)"},
      {"GET", "/api/v1/steps", "processing steps a plan may name"},
      {"GET", "/api/v1/queue", "the run queue"},
      {"POST", "/api/v1/queue/resume", "release a queue held after a failure"},
      {"GET", "/api/v1/runs", "list runs"},
      {"POST", "/api/v1/runs", "submit a plan"},
      {"GET", "/api/v1/runs/{id}", "one run"},
      {"POST", "/api/v1/runs/{id}/abort", "abort a run"},
      {"POST", "/api/v1/runs/{id}/pause", "pause between slices"},
      {"POST", "/api/v1/runs/{id}/resume", "resume a paused run"},
      {"POST", "/api/v1/runs/{id}/process", "run processing steps again on an ended run ({steps: [...]}, default: the plan's)"},
      {"GET", "/api/v1/runs/{id}/events", "the run's documents as Server-Sent Events"},
      {"GET", "/api/v1/runs/{id}/journal", "the per-slice journal"},
      {"GET", "/api/v1/runs/{id}/files", "files of the run folder"},
      {"GET", "/api/v1/runs/{id}/files/{path}", "download a file of the run folder"},
      {"GET", "/api/v1/runs/{id}/preview", "the newest preview of the growing model (preview.bin; ETag: its generation; 404 before the first)"},
      {"GET", "/api/v1/live.png", "the newest slice as PNG"},
      {"GET", "/api/v1/live", "live mode: on or off, channels, frames acquired, shown and dropped"},
      {"POST", "/api/v1/live", "live mode on or off ({on, channel}); refused while a run holds the devices"},
      {"GET", "/api/v1/live/events", "live frames announced as Server-Sent Events (id, time stamp, statistics)"},
      {"GET", "/api/v1/live/frame.png", "the newest live frame as PNG"},
      {"GET", "/api/v1/live/frame.raw", "the newest live frame's pixels (header X-Frame: its metadata)"},
      {"GET", "/api/v1/live/frame.grey", "the newest live frame as 8-bit grey, reduced to ?max=PIXELS (the console's live view)"},
      {"POST", "/api/v1/stop", "stop-all: live off, the run aborted, the queue held, the laser disabled"},
      {"GET", "/api/v1/session", "whether this client is logged in (the console asks first)"},
      {"POST", "/api/v1/session", "log in with the token ({token}): a session cookie"},
      {"GET", "/api/v1/audit", "the audit log: who changed what (?after=ID&limit=N)"},
      {"GET", "/api/v1/retention", "the retention policy's dry run: the finished runs it would delete, and why"},
      {"POST", "/api/v1/retention/apply", "apply the retention policy"},
      {"POST", "/api/v1/runs/{id}/archive", "move a finished run's folder to retention.archive_to"},
      {"POST", "/api/v1/session/end", "log out (the session cookie is revoked)"},
      {"GET", "/", "the operator console"},
      {"GET", "/console/{path}", "the operator console's files"},
  };
  return r;
}

void ApiServer::Impl::setup() {
  const std::string id = "([A-Za-z0-9][A-Za-z0-9._-]{0,63})";
  const std::string name = "([A-Za-z0-9_.-]{1,64})";
  server.new_task_queue = [this] {
    auto* p = new ConnectionPool(config.threads, config.max_connections);
    pool = p;
    return p;
  };
  server.set_payload_max_length(config.max_body_bytes);
  server.set_keep_alive_max_count(100000);
  server.set_keep_alive_timeout(static_cast<time_t>(config.keep_alive_s));
  server.set_read_timeout(static_cast<time_t>(config.request_timeout_s));
  server.set_write_timeout(static_cast<time_t>(config.request_timeout_s));
  server.set_tcp_nodelay(true);

  server.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
    t_arrival = Clock::now();
    t_route = "unmatched";
    if (ConnectionPool::refusing()) {
      // Over limits.max_connections: answered at once, never queued behind the connections served.
      t_route = "refused";
      res.set_header("Retry-After", "1");
      res.set_header("Connection", "close");
      send_json(res, 503, json{{"error", {{"code", "resource_exhausted"},
                                          {"message", fmt::format("too many connections open (limit {})", config.max_connections)}}}});
      return httplib::Server::HandlerResponse::Handled;
    }
    // The console's own files and the session routes are public (they hold no data): the page must load
    // to show its login prompt. Everything else needs the token or a console session.
    const bool public_route = req.path == "/healthz" || req.path == "/" || req.path.rfind("/console/", 0) == 0 ||
                              req.path.rfind("/api/v1/session", 0) == 0;
    auto caller = identify(req);
    t_caller = caller.value_or(Caller{"anonymous", AccessRole::read});
    if (public_route) return httplib::Server::HandlerResponse::Unhandled;
    if (!caller) {
      const std::string auth = req.get_header_value("Authorization");
      t_route = "unauthorized";
      res.set_header("WWW-Authenticate", "Bearer realm=\"lithoscand\"");
      send_json(res, 401, json{{"error", {{"code", "unauthorized"},
                                          {"message", auth.empty() ? "this daemon needs a bearer token (Authorization: Bearer ...)"
                                                                   : "the bearer token is not valid"}}}});
      return httplib::Server::HandlerResponse::Handled;
    }
    const AccessRole needed = required_role(req.method, req.path);
    if (caller->role < needed) {
      t_route = "forbidden";
      send_json(res, 403, json{{"error", {{"code", "forbidden"},
                                          {"message", fmt::format("token '{}' has role {}; {} {} needs {}", caller->name,
                                                                  access_role_name(caller->role), req.method, req.path,
                                                                  access_role_name(needed))}}}});
      return httplib::Server::HandlerResponse::Handled;
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });
  server.set_error_handler([this](const httplib::Request&, httplib::Response& res) {
    if (!res.body.empty()) return;
    if (res.status == 413) {
      send_json(res, 413, json{{"error", {{"code", "resource_exhausted"},
                                          {"message", fmt::format("the request body is larger than the limit of {} bytes",
                                                                  config.max_body_bytes)}}}});
    } else if (res.status == 404) {
      send_json(res, 404, json{{"error", {{"code", "no_route"}, {"message", "no such route (see /api/v1)"}}}});
    } else {
      send_json(res, res.status, json{{"error", {{"code", "http_error"}, {"message", fmt::format("HTTP {}", res.status)}}}});
    }
  });
  server.set_exception_handler([](const httplib::Request&, httplib::Response& res, std::exception_ptr ep) {
    std::string what = "unknown exception";
    try {
      if (ep) std::rethrow_exception(ep);
    } catch (const std::exception& e) {
      what = e.what();
    } catch (...) {
    }
    log::get("daemon")->error("request failed: {}", what);
    send_error(res, Error{Errc::internal, what});
  });
  server.set_logger([this](const httplib::Request& req, const httplib::Response& res) {
    // (a request that httplib refused before routing, e.g. one whose header never ended, never set
    // t_arrival: it is logged but not timed)
    const bool routed = t_arrival != Clock::time_point{};
    const double s = routed ? std::chrono::duration<double>(Clock::now() - t_arrival).count() : 0.0;
    t_arrival = Clock::time_point{};
    if (routed && std::string_view(t_route) != "events") latency.observe(t_route, res.status, s);
    log::get("daemon")->debug("{} {} -> {} ({:.2f} ms)", req.method, req.path, res.status, s * 1e3);
  });

  route("GET", "/", "console", [this](const httplib::Request&, httplib::Response& res) { console_file("index.html", res); });
  route("GET", "/console/([A-Za-z0-9_./-]{1,128})", "console",
        [this](const httplib::Request& req, httplib::Response& res) { console_file(req.matches[1], res); });
  route("GET", "/api/v1/session", "session", [this](const httplib::Request& req, httplib::Response& res) {
    const auto caller = identify(req);
    json j{{"token_required", token_required()}, {"authenticated", caller.has_value()}};
    if (caller) j["caller"] = {{"name", caller->name}, {"role", access_role_name(caller->role)}};
    send_json(res, 200, j);
  });
  route("POST", "/api/v1/session", "session", [this](const httplib::Request& req, httplib::Response& res) {
    auto body = strict_object(req.body, {"token"});
    if (!body) return send_error(res, body.error());
    if (!token_required()) return send_json(res, 200, json{{"token_required", false}, {"authenticated", true}});
    const auto* token = body->contains("token") && (*body)["token"].is_string() ? (*body)["token"].get_ptr<const std::string*>() : nullptr;
    const auto caller = token ? match_token(*token) : std::nullopt;
    if (!caller) return send_json(res, 401, json{{"error", {{"code", "unauthorized"}, {"message", "the token is not valid"}}}});
    manager.audit(caller->name, "login", req.path, "", "", 200);
    const std::string session = sessions.create(*caller);
    res.set_header("Set-Cookie", fmt::format("{}={}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}", ConsoleSessions::kCookie, session,
                                             sessions.lifetime().count()));
    send_json(res, 200, json{{"token_required", true}, {"authenticated", true},
                             {"caller", {{"name", caller->name}, {"role", access_role_name(caller->role)}}}});
  });
  route("POST", "/api/v1/session/end", "session", [this](const httplib::Request& req, httplib::Response& res) {
    sessions.end(ConsoleSessions::from_cookie_header(req.get_header_value("Cookie")));
    res.set_header("Set-Cookie", fmt::format("{}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0", ConsoleSessions::kCookie));
    send_json(res, 200, json{{"token_required", token_required()}, {"authenticated", false}});
  });
  route("GET", "/api/v1/live", "live_state", [this](const httplib::Request&, httplib::Response& res) { send_json(res, 200, manager.live_state()); });
  route("POST", "/api/v1/live", "live_set", [this](const httplib::Request& req, httplib::Response& res) {
    auto body = strict_object(req.body, {"on", "channel", "channels"});
    if (!body) return send_error(res, body.error());
    send(res, manager.set_live(*body));
  });
  route("GET", "/api/v1/live/events", "live_events", [this](const httplib::Request& req, httplib::Response& res) { live_events(req, res); });
  route("GET", "/api/v1/live/frame.png", "live_frame", [this](const httplib::Request& req, httplib::Response& res) {
    auto png = manager.live_frame_png(req.get_param_value("channel"));
    if (!png) return send_error(res, png.error().error, png.error().detail);
    res.set_header("Cache-Control", "no-store");
    res.set_header("X-Frame-Id", std::to_string(png->first));
    send_shared(res, std::move(png->second), "image/png");
  });
  route("GET", "/api/v1/live/frame.raw", "live_frame_raw", [this](const httplib::Request& req, httplib::Response& res) {
    auto raw = manager.live_frame_raw(req.get_param_value("channel"));
    if (!raw) return send_error(res, raw.error().error, raw.error().detail);
    res.set_header("Cache-Control", "no-store");
    res.set_header("X-Frame-Id", std::to_string(raw->meta["id"].get<std::uint64_t>()));
    res.set_header("X-Frame", raw->meta.dump());  // the frame's metadata as one JSON line
    send_shared(res, std::move(raw->bytes), "application/octet-stream");
  });
  route("GET", "/api/v1/live/frame.grey", "live_frame_grey", [this](const httplib::Request& req, httplib::Response& res) {
    std::uint32_t max_side = 0;
    if (req.has_param("max")) {
      const std::string v = req.get_param_value("max");
      const auto [end, ec] = std::from_chars(v.data(), v.data() + v.size(), max_side);
      if (ec != std::errc{} || end != v.data() + v.size() || max_side > 65536) {
        return send_error(res, Error{Errc::invalid_argument, fmt::format("parameter 'max': '{}' is not a size in pixels (0 to 65536)", v)});
      }
    }
    auto grey = manager.live_frame_grey(req.get_param_value("channel"), max_side);
    if (!grey) return send_error(res, grey.error().error, grey.error().detail);
    res.set_header("Cache-Control", "no-store");
    res.set_header("X-Frame-Id", std::to_string(grey->meta["id"].get<std::uint64_t>()));
    res.set_header("X-Frame", grey->meta.dump());
    send_shared(res, std::move(grey->bytes), "application/octet-stream");
  });
  route("POST", "/api/v1/stop", "stop", [this](const httplib::Request& req, httplib::Response& res) {
    auto body = strict_object(req.body, {});
    if (!body) return send_error(res, body.error());
    send_json(res, 200, manager.stop_all());
  });
  route("GET", "/healthz", "healthz", [this](const httplib::Request&, httplib::Response& res) { send_json(res, 200, manager.health()); });
  route("GET", "/metrics", "metrics", [this](const httplib::Request&, httplib::Response& res) {
    res.set_content(manager.metrics() + latency.text() + limits_metrics(), "text/plain; version=0.0.4; charset=utf-8");
  });
  route("GET", "/api/v1", "index", [](const httplib::Request&, httplib::Response& res) {
    json r = json::array();
    for (const auto& x : routes()) r.push_back({{"method", x.method}, {"path", x.path}, {"summary", x.summary}});
    send_json(res, 200, json{{"api", "lithoscand"}, {"version", "v1"}, {"routes", r}});
  });
  route("GET", "/api/v1/devices", "devices", [this](const httplib::Request&, httplib::Response& res) { send_json(res, 200, manager.devices()); });
  route("GET", ("/api/v1/devices/" + name).c_str(), "device",
        [this](const httplib::Request& req, httplib::Response& res) { send(res, manager.device(req.matches[1])); });
  route("GET", ("/api/v1/devices/" + name + "/properties/" + name).c_str(), "property",
        [this](const httplib::Request& req, httplib::Response& res) { send(res, manager.property(req.matches[1], req.matches[2])); });
  route("PUT", ("/api/v1/devices/" + name + "/properties/" + name).c_str(), "property_set",
        [this](const httplib::Request& req, httplib::Response& res) {
          auto body = strict_object(req.body, {"value"});
          if (!body) return send_error(res, body.error());
          if (!body->contains("value")) return send_error(res, Error{Errc::invalid_argument, "missing field 'value'"});
          send(res, manager.set_property(req.matches[1], req.matches[2], (*body)["value"]));
        });
  route("GET", "/api/v1/steps", "steps", [this](const httplib::Request&, httplib::Response& res) { send_json(res, 200, manager.steps()); });
  route("GET", "/api/v1/queue", "queue", [this](const httplib::Request&, httplib::Response& res) { send_json(res, 200, manager.queue()); });
  route("POST", "/api/v1/queue/resume", "queue_resume", [this](const httplib::Request& req, httplib::Response& res) {
    auto body = strict_object(req.body, {});
    if (!body) return send_error(res, body.error());
    send_json(res, 200, manager.release_queue());
  });
  route("GET", "/api/v1/audit", "audit", [this](const httplib::Request& req, httplib::Response& res) {
    std::int64_t after = 0, limit = 1000;
    for (auto [key, target] : {std::pair<const char*, std::int64_t*>{"after", &after}, {"limit", &limit}}) {
      const std::string v = req.get_param_value(key);
      if (v.empty()) continue;
      const auto [p, ec] = std::from_chars(v.data(), v.data() + v.size(), *target);
      if (ec != std::errc() || p != v.data() + v.size() || *target < 0) {
        return send_error(res, Error{Errc::invalid_argument, fmt::format("{}={} is not a non-negative integer", key, v)});
      }
    }
    send(res, manager.audit_log(after, static_cast<std::size_t>(std::clamp<std::int64_t>(limit, 1, 10000))));
  });
  route("GET", "/api/v1/retention", "retention", [this](const httplib::Request&, httplib::Response& res) { send(res, manager.retention(false)); });
  route("POST", "/api/v1/retention/apply", "retention_apply", [this](const httplib::Request& req, httplib::Response& res) {
    auto body = strict_object(req.body, {});
    if (!body) return send_error(res, body.error());
    send(res, manager.retention(true));
  });
  route("POST", ("/api/v1/runs/" + id + "/archive").c_str(), "archive", [this](const httplib::Request& req, httplib::Response& res) {
    auto body = strict_object(req.body, {});
    if (!body) return send_error(res, body.error());
    send(res, manager.archive(req.matches[1]));
  });
  route("GET", "/api/v1/runs", "runs", [this](const httplib::Request& req, httplib::Response& res) {
    const std::string state = req.get_param_value("state");
    if (!state.empty() && state != kQueued && state != kRunning && state != kPaused && !is_terminal_state(state)) {
      return send_error(res, Error{Errc::invalid_argument, fmt::format("state '{}' is not a run state", state)},
                        {{"allowed", {kQueued, kRunning, kPaused, kDone, kFailed, kAborted, kInterrupted}}});
    }
    send_json(res, 200, manager.list(state));
  });
  route("POST", "/api/v1/runs", "submit", [this](const httplib::Request& req, httplib::Response& res) {
    const std::string type = req.get_header_value("Content-Type");
    const bool yaml = type.find("yaml") != std::string::npos;
    if (!yaml && !type.empty() && type.find("json") == std::string::npos) {
      return send_error(res, Error{Errc::invalid_argument, fmt::format("Content-Type '{}' is not accepted", type)},
                        {{"allowed", {"application/json", "application/yaml"}}});
    }
    if (req.body.empty()) return send_error(res, Error{Errc::parse_error, "the body is empty: send a plan"});
    auto r = manager.submit(req.body, !yaml);
    if (r) res.set_header("Location", "/api/v1/runs/" + (*r)["id"].get<std::string>());
    send(res, r, 201);
  });
  route("GET", ("/api/v1/runs/" + id).c_str(), "run",
        [this](const httplib::Request& req, httplib::Response& res) { send(res, manager.get(req.matches[1])); });
  for (const char* action : {"abort", "pause", "resume"}) {
    route("POST", ("/api/v1/runs/" + id + "/" + action).c_str(), action,
          [this, a = std::string(action)](const httplib::Request& req, httplib::Response& res) {
            auto body = strict_object(req.body, {});
            if (!body) return send_error(res, body.error());
            const std::string run = req.matches[1];
            send(res, a == "abort" ? manager.abort(run) : a == "pause" ? manager.pause(run) : manager.resume(run));
          });
  }
  route("POST", ("/api/v1/runs/" + id + "/process").c_str(), "process", [this](const httplib::Request& req, httplib::Response& res) {
    auto body = strict_object(req.body, {"steps"});
    if (!body) return send_error(res, body.error());
    send(res, manager.process(req.matches[1], *body), 202);
  });
  route("GET", ("/api/v1/runs/" + id + "/events").c_str(), "events",
        [this](const httplib::Request& req, httplib::Response& res) { events(req, res); });
  route("GET", ("/api/v1/runs/" + id + "/journal").c_str(), "journal",
        [this](const httplib::Request& req, httplib::Response& res) { send(res, manager.journal(req.matches[1])); });
  route("GET", ("/api/v1/runs/" + id + "/files").c_str(), "files", [this](const httplib::Request& req, httplib::Response& res) {
    auto folder = manager.folder(req.matches[1]);
    if (!folder) return send_error(res, folder.error().error);
    send_json(res, 200, json{{"run_id", req.matches[1].str()}, {"files", list_files(*folder)}});
  });
  route("GET", ("/api/v1/runs/" + id + "/files/(.+)").c_str(), "file",
        [this](const httplib::Request& req, httplib::Response& res) { download(req, res); });
  route("GET", ("/api/v1/runs/" + id + "/preview").c_str(), "preview",
        [this](const httplib::Request& req, httplib::Response& res) { preview(req, res); });
  route("GET", "/api/v1/live.png", "live", [this](const httplib::Request& req, httplib::Response& res) {
    auto png = manager.live_png(req.get_param_value("channel"));
    if (!png) return send_error(res, png.error().error, png.error().detail);
    res.set_header("Cache-Control", "no-store");
    send_shared(res, std::move(*png), "image/png");
  });
}

void ApiServer::Impl::events(const httplib::Request& req, httplib::Response& res) {
  const std::string run = req.matches[1];
  if (!manager.has_run(run)) return send_error(res, Error{Errc::not_found, fmt::format("no run '{}'", run)});
  std::uint64_t from = 1;
  std::string last = req.get_header_value("Last-Event-ID");
  std::string text = !last.empty() ? last : req.get_param_value("from");
  if (!text.empty()) {
    std::uint64_t v = 0;
    auto [p, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
    if (ec != std::errc() || p != text.data() + text.size()) {
      return send_error(res, Error{Errc::invalid_argument, fmt::format("'{}' is not an event id (a whole number)", text)});
    }
    from = last.empty() ? std::max<std::uint64_t>(v, 1) : v + 1;
  }
  if (!open_stream(req, res)) return;
  auto& hub = manager.hub();
  auto next = std::make_shared<std::uint64_t>(from);
  auto first = std::make_shared<bool>(true);
  const RunStore* store = &manager.store();
  res.set_chunked_content_provider(
      "text/event-stream",
      [&hub, store, run, next, first](std::size_t, httplib::DataSink& sink) {
        std::string out;
        if (*first) {
          out = "retry: 1000\n\n";
          *first = false;
        }
        auto batch = hub.wait(run, *next, std::chrono::milliseconds(10000));
        if (batch.stopping) {
          sink.done();
          return true;
        }
        auto add = [&](const StoredDocument& d) {
          out += fmt::format("id: {}\nevent: {}\ndata: {}\n\n", d.seq, d.kind, d.body);
          *next = d.seq + 1;
        };
        if (batch.behind) {
          auto docs = store->documents(run, *next, 512);
          if (docs) {
            for (const auto& d : *docs) add(d);
          }
        } else {
          for (const auto& d : batch.documents) add(*d);
        }
        const bool done = batch.terminal && *next > batch.last_seq;
        if (out.empty() && !done) out = ": keep-alive\n\n";
        if (!out.empty() && !sink.write(out.data(), out.size())) return false;
        if (done) sink.done();
        return true;
      },
      [this, client = req.remote_addr](bool) { close_stream(client); });
}

std::optional<Caller> ApiServer::Impl::identify(const httplib::Request& req) {
  if (!token_required()) return Caller{"local", AccessRole::admin};  // loopback only (check_config)
  const std::string auth = req.get_header_value("Authorization");
  constexpr std::string_view prefix = "Bearer ";
  if (auth.size() > prefix.size() && auth.compare(0, prefix.size(), prefix) == 0) {
    return match_token(std::string_view(auth).substr(prefix.size()));
  }
  return sessions.valid(ConsoleSessions::from_cookie_header(req.get_header_value("Cookie")));
}

// An event stream may open (counted in the hub) unless max_streams are open already: then 503 with
// Retry-After, and false.
bool ApiServer::Impl::open_stream(const httplib::Request& req, httplib::Response& res) {
  auto& hub = manager.hub();
  auto refuse = [&](std::string message) {
    res.set_header("Retry-After", "5");
    send_json(res, 503, json{{"error", {{"code", "resource_exhausted"}, {"message", std::move(message)}}}});
    return false;
  };
  {
    std::lock_guard lock(streams_mutex);
    if (hub.streams() >= config.max_streams) {
      ++streams_refused;
      return refuse(fmt::format("too many event streams open (limit {})", config.max_streams));
    }
    auto& mine = streams_by_client[req.remote_addr];
    if (mine >= config.max_streams_per_client) {
      ++streams_refused;
      return refuse(fmt::format("this client ({}) has {} event streams open (limit {} a client)", req.remote_addr, mine,
                                config.max_streams_per_client));
    }
    ++mine;
    hub.stream_opened();
  }
  res.set_header("Cache-Control", "no-cache");
  return true;
}

void ApiServer::Impl::close_stream(const std::string& client) {
  std::lock_guard lock(streams_mutex);
  manager.hub().stream_closed();
  auto it = streams_by_client.find(client);
  if (it != streams_by_client.end() && --it->second == 0) streams_by_client.erase(it);
}

void ApiServer::Impl::console_file(const std::string& path, httplib::Response& res) {
  std::string_view body;
  if (const ConsoleAsset* a = find_console_asset(path)) {
    body = a->body;
  } else if (const std::string* v = vendor_file(path)) {
    body = *v;
  } else {
    const bool vendor = path.rfind("vendor/three/", 0) == 0;
    return send_error(res, Error{Errc::not_found, vendor ? fmt::format("the console has no file '{}' (the model view needs Debian's "
                                                                      "libjs-three: tools/install-deps.sh)", path)
                                                         : fmt::format("the console has no file '{}'", path)});
  }
  res.set_header("Content-Security-Policy", std::string(console_csp()));
  res.set_header("X-Content-Type-Options", "nosniff");
  res.set_header("Referrer-Policy", "no-referrer");
  res.set_header("Cache-Control", path.rfind("vendor/", 0) == 0 ? "max-age=86400" : "no-cache");
  res.set_content(body.data(), body.size(), std::string(console_mime(path)).c_str());
}

// Live frames as Server-Sent Events: `live` when live mode goes on or off (the state as GET /live says
// it), `frame` for each new frame (id, acquisition time stamp, per-channel statistics); the page then
// fetches /api/v1/live/frame.png. A slow client skips frames (newest wins); it never slows the scan.
void ApiServer::Impl::live_events(const httplib::Request& req, httplib::Response& res) {
  if (!open_stream(req, res)) return;
  struct Position {
    std::uint64_t generation = RunManager::kLiveUnknown, frame = 0;
    bool first = true;
  };
  auto pos = std::make_shared<Position>();
  res.set_chunked_content_provider(
      "text/event-stream",
      [this, pos](std::size_t, httplib::DataSink& sink) {
        std::string out;
        if (pos->first) {
          out = "retry: 1000\n\n";
          pos->first = false;
        }
        auto msg = manager.wait_live(pos->generation, pos->frame, std::chrono::milliseconds(10000));
        if (msg && msg->event == "end") {
          sink.done();
          return true;
        }
        if (msg) {
          if (msg->event == "live") {
            pos->generation = msg->generation;
            pos->frame = 0;
          } else {
            pos->frame = msg->frame_id;
          }
          out += fmt::format("event: {}\ndata: {}\n\n", msg->event, msg->data.dump());
        } else if (out.empty()) {
          out = ": keep-alive\n\n";
        }
        return sink.write(out.data(), out.size());
      },
      [this, client = req.remote_addr](bool) { close_stream(client); });
}

void ApiServer::Impl::download(const httplib::Request& req, httplib::Response& res) {
  auto folder = manager.folder(req.matches[1]);
  if (!folder) return send_error(res, folder.error().error);
  auto file = confined(*folder, req.matches[2]);
  if (!file) return send_error(res, file.error());
  const int fd = ::open(file->c_str(), O_RDONLY | O_CLOEXEC | O_NOFOLLOW);
  if (fd < 0) return send_error(res, Error{Errc::not_found, fmt::format("cannot open '{}'", req.matches[2].str())});
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    return send_error(res, Error{Errc::not_found, "not a regular file"});
  }
  manager.note_fetched(req.matches[1]);  // the retention policy keeps runs nobody has downloaded
  res.set_header("Content-Disposition", fmt::format("attachment; filename=\"{}\"", file->filename().string()));
  auto shared_fd = std::make_shared<int>(fd);
  res.set_content_provider(
      static_cast<std::size_t>(st.st_size), mime_of(*file),
      [shared_fd](std::size_t offset, std::size_t length, httplib::DataSink& sink) {
        std::vector<char> buf(std::min<std::size_t>(length, 1 << 20));
        const auto n = ::pread(*shared_fd, buf.data(), buf.size(), static_cast<off_t>(offset));
        if (n <= 0) return false;
        return sink.write(buf.data(), static_cast<std::size_t>(n));
      },
      [shared_fd](bool) { ::close(*shared_fd); });
}

// The growing model of reconstruct (docs/file-formats.md "preview.bin"): read whole (a few MB; the step
// renames each generation into place, so a read sees one generation), its generation as the ETag.
void ApiServer::Impl::preview(const httplib::Request& req, httplib::Response& res) {
  const std::string run = req.matches[1];
  auto folder = manager.folder(run);
  if (!folder) return send_error(res, folder.error().error);
  const auto file = *folder / "results" / "reconstruct" / "preview.bin";
  auto bytes = read_file(file);
  if (!bytes) {
    return send_error(res, Error{Errc::not_found, fmt::format("run {} has no preview yet (a z-stack with the reconstruct step publishes one "
                                                              "every preview_every slices)", run)});
  }
  auto header = formats::decode_mesh_preview_header(*bytes, "results/reconstruct/preview.bin");
  if (!header) return send_error(res, Error{Errc::internal, header.error().message});
  const std::string etag = fmt::format("\"preview-{}\"", header->generation);
  res.set_header("ETag", etag);
  res.set_header("Cache-Control", "no-cache");
  res.set_header("X-Preview-Generation", std::to_string(header->generation));
  res.set_header("X-Preview-Final", (header->flags & formats::kMeshPreviewFinal) ? "true" : "false");
  if (req.get_header_value("If-None-Match") == etag) {
    res.status = 304;
    return;
  }
  res.set_content(std::move(*bytes), "application/octet-stream");
}

ApiServer::ApiServer(RunManager& manager, DaemonConfig config) : impl_(std::make_unique<Impl>(manager, std::move(config))) {
  impl_->setup();
}

ApiServer::~ApiServer() = default;

Result<int> ApiServer::bind() {
  auto& c = impl_->config;
  if (!impl_->server.is_valid()) {
    return fail(Errc::invalid_argument, "tls: cannot use the certificate {} with the key {} (PEM files that belong together?)",
                c.tls_cert.string(), c.tls_key.string());
  }
  int port = c.port;
  if (port == 0) {
    port = impl_->server.bind_to_any_port(c.host);
    if (port <= 0) return fail(Errc::io_error, "cannot listen on {}: no free port", c.host);
  } else if (!impl_->server.bind_to_port(c.host, port)) {
    return fail(Errc::io_error, "cannot listen on {}:{} (in use, or not an address of this machine)", c.host, port);
  }
  impl_->port = port;
  // cpp-httplib listens with a backlog of 5 (a compile-time constant of the Debian library): 50 clients
  // connecting at once then lose SYNs and wait a second for the retransmission. Raise the backlog of
  // our listening socket (listen() again on it only changes the backlog).
  for (int fd = 0; fd < 1024; ++fd) {
    int accepting = 0;
    socklen_t len = sizeof accepting;
    if (::getsockopt(fd, SOL_SOCKET, SO_ACCEPTCONN, &accepting, &len) != 0 || accepting == 0) continue;
    sockaddr_storage addr{};
    socklen_t alen = sizeof addr;
    if (::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &alen) != 0) continue;
    int bound = -1;
    if (addr.ss_family == AF_INET) bound = ntohs(reinterpret_cast<sockaddr_in*>(&addr)->sin_port);
    if (addr.ss_family == AF_INET6) bound = ntohs(reinterpret_cast<sockaddr_in6*>(&addr)->sin6_port);
    if (bound == port) ::listen(fd, 512);
  }
  return port;
}

void ApiServer::listen() { impl_->server.listen_after_bind(); }

void ApiServer::stop() { impl_->server.stop(); }

}  // namespace lithoscan::daemon
