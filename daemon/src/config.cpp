// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/daemon/config.hpp"

#include <arpa/inet.h>

#include <algorithm>
#include <charconv>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/files.hpp"

namespace lithoscan::daemon {
namespace {

std::filesystem::path relative_to(const std::filesystem::path& base, const std::string& p) {
  std::filesystem::path path(p);
  return path.is_absolute() ? path : base / path;
}

Result<std::size_t> positive(const ConfigNode& node, std::string_view key, std::size_t fallback, std::size_t upper) {
  auto v = node.get_or<std::int64_t>(key, static_cast<std::int64_t>(fallback));
  if (!v) return fail(v.error());
  if (*v < 1 || static_cast<std::uint64_t>(*v) > upper) {
    return fail(node.child(key)->error(Errc::invalid_argument, fmt::format("{} is out of range (limits: 1 to {})", *v, upper)));
  }
  return static_cast<std::size_t>(*v);
}

}  // namespace

Result<std::pair<std::string, int>> parse_listen(std::string_view text) {
  std::string_view host, port;
  if (!text.empty() && text.front() == '[') {
    const auto close = text.find(']');
    if (close == std::string_view::npos || close + 1 >= text.size() || text[close + 1] != ':') {
      return fail(Errc::invalid_argument, "listen '{}': expected [ipv6]:port", text);
    }
    host = text.substr(1, close - 1);
    port = text.substr(close + 2);
  } else {
    const auto colon = text.rfind(':');
    if (colon == std::string_view::npos) return fail(Errc::invalid_argument, "listen '{}': expected host:port", text);
    host = text.substr(0, colon);
    port = text.substr(colon + 1);
  }
  int p = -1;
  auto [ptr, ec] = std::from_chars(port.data(), port.data() + port.size(), p);
  if (host.empty() || ec != std::errc() || ptr != port.data() + port.size() || p < 0 || p > 65535) {
    return fail(Errc::invalid_argument, "listen '{}': expected host:port with a port from 0 to 65535", text);
  }
  return std::make_pair(std::string(host), p);
}

bool is_loopback(std::string_view host) {
  if (host == "localhost") return true;
  const std::string h(host);
  in_addr v4{};
  if (inet_pton(AF_INET, h.c_str(), &v4) == 1) return (ntohl(v4.s_addr) >> 24) == 127;
  in6_addr v6{};
  if (inet_pton(AF_INET6, h.c_str(), &v6) == 1) return IN6_IS_ADDR_LOOPBACK(&v6);
  return false;
}

std::string_view access_role_name(AccessRole r) noexcept {
  switch (r) {
    case AccessRole::read: return "read";
    case AccessRole::operator_: return "operator";
    case AccessRole::admin: return "admin";
  }
  return "read";
}

const std::vector<std::string>& alert_events() {
  static const std::vector<std::string> events{"run_failed", "queue_held", "disk_low", "device_error", "watchdog"};
  return events;
}

namespace {

Result<AlertConfig> parse_alerts(const ConfigNode& n) {
  AlertConfig a;
  LITHOSCAN_TRY(n.check_keys({"webhooks", "command", "retry", "timeout_ms", "disk_low_gb"}));
  if (auto hooks = n.optional_child("webhooks")) {
    auto list = hooks->elements();
    if (!list) return fail(list.error());
    for (const auto& h : *list) {
      LITHOSCAN_TRY(h.check_keys({"url", "events"}));
      Webhook w;
      auto url = h.get<std::string>("url");
      if (!url) return fail(url.error());
      const bool http = url->starts_with("http://"), https = url->starts_with("https://");
      const std::string rest = url->substr(http ? 7 : https ? 8 : 0);
      if ((!http && !https) || rest.empty() || rest.front() == '/' || rest.front() == ':') {
        return fail(h.child("url")->error(Errc::invalid_argument, fmt::format("'{}' is not an http:// or https:// URL with a host", *url)));
      }
      w.url = *url;
      if (auto ev = h.optional_child("events")) {
        auto names = ev->elements();
        if (!names) return fail(names.error());
        for (const auto& e : *names) {
          auto name = e.as<std::string>();
          if (!name) return fail(name.error());
          const auto& known = alert_events();
          if (std::find(known.begin(), known.end(), *name) == known.end()) {
            return fail(e.error(Errc::invalid_argument, fmt::format("unknown event '{}' (events: {})", *name, fmt::join(known, ", "))));
          }
          w.events.push_back(*name);
        }
      }
      a.webhooks.push_back(std::move(w));
    }
  }
  auto command = n.get_or<std::string>("command", "");
  if (!command) return fail(command.error());
  a.command = *command;
  if (auto r = n.optional_child("retry")) {
    LITHOSCAN_TRY(r->check_keys({"attempts", "backoff_ms", "max_backoff_ms"}));
    auto at = positive(*r, "attempts", static_cast<std::size_t>(a.attempts), 100);
    if (!at) return fail(at.error());
    a.attempts = static_cast<int>(*at);
    auto b = positive(*r, "backoff_ms", static_cast<std::size_t>(a.backoff.count()), 3600000);
    if (!b) return fail(b.error());
    a.backoff = std::chrono::milliseconds(*b);
    auto m = positive(*r, "max_backoff_ms", static_cast<std::size_t>(a.max_backoff.count()), 3600000);
    if (!m) return fail(m.error());
    a.max_backoff = std::chrono::milliseconds(*m);
  }
  auto t = positive(n, "timeout_ms", static_cast<std::size_t>(a.timeout.count()), 600000);
  if (!t) return fail(t.error());
  a.timeout = std::chrono::milliseconds(*t);
  auto gb = n.get_or<double>("disk_low_gb", static_cast<double>(a.disk_low_bytes) / (1ull << 30));
  if (!gb) return fail(gb.error());
  if (*gb < 0) return fail(n.child("disk_low_gb")->error(Errc::invalid_argument, "must not be negative"));
  a.disk_low_bytes = static_cast<std::uint64_t>(*gb * static_cast<double>(1ull << 30));
  return a;
}

}  // namespace

Result<void> check_config(const DaemonConfig& c) {
  if (!is_loopback(c.host) && c.token.empty() && c.tokens.empty()) {
    return fail(Errc::invalid_argument,
                "refusing to listen on {} without a token: a non-loopback address needs `token:` (or token_file) in the "
                "configuration",
                c.host);
  }
  if (c.storage.empty()) return fail(Errc::invalid_argument, "storage: an empty path");
  return {};
}

Result<DaemonConfig> load_daemon_config(const std::filesystem::path& file) {
  auto doc = load_config_file(file);
  if (!doc) return fail(doc.error());
  DaemonConfig c;
  const auto base = file.parent_path();
  if (!doc->defined()) return c;
  if (!doc->is_map()) return fail(doc->error(Errc::parse_error, "expected a map of settings"));
  LITHOSCAN_TRY(doc->check_keys({"profile", "storage", "listen", "token", "token_file", "limits", "engine", "processing", "alerts", "tokens", "retention", "tls"}));
  if (auto n = doc->optional_child("profile")) {
    auto v = n->as<std::string>();
    if (!v) return fail(v.error());
    c.profile = relative_to(base, *v).string();
  }
  if (auto n = doc->optional_child("storage")) {
    auto v = n->as<std::string>();
    if (!v) return fail(v.error());
    c.storage = relative_to(base, *v);
  }
  if (auto n = doc->optional_child("listen")) {
    auto v = n->as<std::string>();
    if (!v) return fail(v.error());
    auto hp = parse_listen(*v);
    if (!hp) return fail(n->error(Errc::invalid_argument, hp.error().message));
    c.host = hp->first;
    c.port = hp->second;
  }
  auto token = doc->get_or<std::string>("token", "");
  if (!token) return fail(token.error());
  c.token = *token;
  if (auto n = doc->optional_child("token_file")) {
    auto v = n->as<std::string>();
    if (!v) return fail(v.error());
    auto text = read_file(relative_to(base, *v));
    if (!text) return fail(n->error(Errc::not_found, text.error().message));
    std::string t = *text;
    while (!t.empty() && (t.back() == '\n' || t.back() == '\r' || t.back() == ' ')) t.pop_back();
    if (t.empty()) return fail(n->error(Errc::invalid_argument, "the token file is empty"));
    c.token = t;
  }
  if (auto n = doc->optional_child("tokens")) {
    auto list = n->elements();
    if (!list) return fail(list.error());
    for (const auto& e : *list) {
      LITHOSCAN_TRY(e.check_keys({"name", "token", "token_file", "role"}));
      ApiToken t;
      auto name = e.get<std::string>("name");
      if (!name) return fail(name.error());
      t.name = *name;
      if (std::any_of(c.tokens.begin(), c.tokens.end(), [&](const ApiToken& o) { return o.name == t.name; }) || t.name == "token" ||
          t.name == "local") {
        return fail(e.child("name")->error(Errc::invalid_argument, fmt::format("the token name '{}' is taken", t.name)));
      }
      auto role = e.get<std::string>("role");
      if (!role) return fail(role.error());
      if (*role == "read") t.role = AccessRole::read;
      else if (*role == "operator") t.role = AccessRole::operator_;
      else if (*role == "admin") t.role = AccessRole::admin;
      else return fail(e.child("role")->error(Errc::invalid_argument, fmt::format("unknown role '{}' (roles: read, operator, admin)", *role)));
      if (auto f = e.optional_child("token_file")) {
        auto v = f->as<std::string>();
        if (!v) return fail(v.error());
        auto text = read_file(relative_to(base, *v));
        if (!text) return fail(f->error(Errc::not_found, text.error().message));
        t.token = *text;
        while (!t.token.empty() && (t.token.back() == '\n' || t.token.back() == '\r' || t.token.back() == ' ')) t.token.pop_back();
      } else {
        auto v = e.get<std::string>("token");
        if (!v) return fail(v.error());
        t.token = *v;
      }
      if (t.token.size() < 16) {
        return fail(e.error(Errc::invalid_argument, fmt::format("token '{}' is shorter than 16 characters", t.name)));
      }
      c.tokens.push_back(std::move(t));
    }
  }
  if (auto n = doc->optional_child("limits")) {
    LITHOSCAN_TRY(n->check_keys({"max_body_bytes", "threads", "max_connections", "max_streams", "max_streams_per_client",
                                 "request_timeout_s", "keep_alive_s"}));
    auto b = positive(*n, "max_body_bytes", c.max_body_bytes, std::size_t{1} << 30);
    if (!b) return fail(b.error());
    c.max_body_bytes = *b;
    auto t = positive(*n, "threads", c.threads, 1024);
    if (!t) return fail(t.error());
    c.threads = *t;
    auto mc = positive(*n, "max_connections", c.max_connections, 65536);
    if (!mc) return fail(mc.error());
    c.max_connections = *mc;
    // (left out, max_streams follows a smaller max_connections: half of it)
    if (!n->optional_child("max_streams")) c.max_streams = std::min(c.max_streams, std::max<std::size_t>(c.max_connections / 2, 1));
    auto s = positive(*n, "max_streams", c.max_streams, 65536);
    if (!s) return fail(s.error());
    c.max_streams = *s;
    auto sc = positive(*n, "max_streams_per_client", c.max_streams_per_client, 65536);
    if (!sc) return fail(sc.error());
    c.max_streams_per_client = *sc;
    auto rt = positive(*n, "request_timeout_s", c.request_timeout_s, 3600);
    if (!rt) return fail(rt.error());
    c.request_timeout_s = *rt;
    auto ka = positive(*n, "keep_alive_s", c.keep_alive_s, 3600);
    if (!ka) return fail(ka.error());
    c.keep_alive_s = *ka;
    if (c.max_streams >= c.max_connections) {
      return fail(n->error(Errc::invalid_argument, fmt::format("max_streams ({}) must be below max_connections ({}): every stream holds "
                                                               "a connection, and /healthz needs one too",
                                                               c.max_streams, c.max_connections)));
    }
  }
  if (auto n = doc->optional_child("engine")) {
    LITHOSCAN_TRY(n->check_keys({"queue_capacity", "queue_timeout_ms", "fsync", "max_group", "max_durable_latency_ms"}));
    auto q = positive(*n, "queue_capacity", c.engine_queue, 4096);
    if (!q) return fail(q.error());
    c.engine_queue = *q;
    auto g = positive(*n, "max_group", c.engine_max_group, 1024);
    if (!g) return fail(g.error());
    c.engine_max_group = *g;
    // A bound is always set (issue 23): 0 or below is refused rather than read as "none".
    auto lat = positive(*n, "max_durable_latency_ms", static_cast<std::size_t>(c.engine_max_durable_latency.count()), 3600000);
    if (!lat) return fail(lat.error());
    c.engine_max_durable_latency = std::chrono::milliseconds(static_cast<std::int64_t>(*lat));
    auto t = positive(*n, "queue_timeout_ms", static_cast<std::size_t>(c.engine_queue_timeout.count()), 3600000);
    if (!t) return fail(t.error());
    c.engine_queue_timeout = std::chrono::milliseconds(*t);
    auto f = n->get_or<bool>("fsync", true);
    if (!f) return fail(f.error());
    c.fsync = *f;
  }
  if (auto n = doc->optional_child("processing")) {
    LITHOSCAN_TRY(n->check_keys({"queue_capacity", "queue_timeout_ms", "delay_ms", "offload", "slurm"}));
    if (auto o = n->optional_child("offload")) {
      auto to = o->as<std::string>();
      if (!to) return fail(to.error());
      if (*to == "slurm") {
        c.offload.enabled = true;
      } else if (*to != "none") {
        return fail(o->error(Errc::invalid_argument, fmt::format("'{}': offload to slurm or none", *to)));
      }
    }
    if (auto sl = n->optional_child("slurm")) {
      LITHOSCAN_TRY(sl->check_keys({"partition", "account", "time", "mem", "sbatch", "program", "retries", "poll_s"}));
      for (auto [key, target] : {std::pair<const char*, std::string*>{"partition", &c.offload.slurm.partition}, {"account", &c.offload.slurm.account},
                                 {"time", &c.offload.slurm.time}, {"mem", &c.offload.slurm.mem}}) {
        auto v = sl->get_or<std::string>(key, *target);
        if (!v) return fail(v.error());
        *target = *v;
      }
      if (auto sb = sl->optional_child("sbatch")) {
        auto v = sb->as<std::string>();
        if (!v) return fail(v.error());
        c.offload.slurm.use_sbatch(*v);  // squeue, scontrol and sinfo beside it
      }
      if (auto pr = sl->optional_child("program")) {
        auto v = pr->as<std::string>();
        if (!v) return fail(v.error());
        c.offload.program = relative_to(base, *v);
      }
      auto r = sl->get_or<int>("retries", c.offload.retries);
      if (!r) return fail(r.error());
      if (*r < 0 || *r > 10) return fail(sl->child("retries")->error(Errc::invalid_argument, fmt::format("{} is out of range (limits: 0 to 10)", *r)));
      c.offload.retries = *r;
      auto poll = sl->get_or<double>("poll_s", 5.0);
      if (!poll) return fail(poll.error());
      if (*poll < 0.1 || *poll > 3600) return fail(sl->child("poll_s")->error(Errc::invalid_argument, fmt::format("{} is out of range (limits: 0.1 to 3600)", *poll)));
      c.offload.poll = std::chrono::milliseconds(static_cast<std::int64_t>(*poll * 1000));
    }
    auto q = positive(*n, "queue_capacity", c.processing_queue, 4096);
    if (!q) return fail(q.error());
    c.processing_queue = *q;
    auto t = positive(*n, "queue_timeout_ms", static_cast<std::size_t>(c.processing_queue_timeout.count()), 3600000);
    if (!t) return fail(t.error());
    c.processing_queue_timeout = std::chrono::milliseconds(*t);
    auto d = n->get_or<std::int64_t>("delay_ms", 0);
    if (!d) return fail(d.error());
    if (*d < 0 || *d > 60000) return fail(n->child("delay_ms")->error(Errc::invalid_argument, fmt::format("{} is out of range (limits: 0 to 60000)", *d)));
    c.processing_delay = std::chrono::milliseconds(*d);
  }
  if (auto n = doc->optional_child("tls")) {
    LITHOSCAN_TRY(n->check_keys({"cert", "key"}));
    for (auto [key, target] : {std::pair<const char*, std::filesystem::path*>{"cert", &c.tls_cert}, {"key", &c.tls_key}}) {
      auto v = n->get<std::string>(key);
      if (!v) return fail(v.error());
      *target = relative_to(base, *v);
      std::error_code ec;
      if (!std::filesystem::is_regular_file(*target, ec)) {
        return fail(n->child(key)->error(Errc::not_found, fmt::format("{}: no such file", target->string())));
      }
    }
  }
  if (auto n = doc->optional_child("retention")) {
    LITHOSCAN_TRY(n->check_keys({"keep_days", "keep_gb", "unfetched", "archive_to", "apply_every_h"}));
    for (auto [key, target] : {std::pair<const char*, std::optional<double>*>{"keep_days", &c.retention.keep_days}, {"keep_gb", &c.retention.keep_gb}}) {
      if (auto k = n->optional_child(key)) {
        auto v = k->as<double>();
        if (!v) return fail(v.error());
        if (!(*v > 0)) return fail(k->error(Errc::invalid_argument, "must be above 0"));
        *target = *v;
      }
    }
    auto unfetched = n->optional_child("unfetched");
    if (c.retention.active() && !unfetched) {
      return fail(n->error(Errc::invalid_argument, "a retention policy must say what happens to runs nobody has downloaded or archived: "
                                                   "add `unfetched: keep` (they stay) or `unfetched: delete`"));
    }
    if (unfetched) {
      auto v = unfetched->as<std::string>();
      if (!v) return fail(v.error());
      if (*v != "keep" && *v != "delete") return fail(unfetched->error(Errc::invalid_argument, fmt::format("'{}' is neither keep nor delete", *v)));
      c.retention.delete_unfetched = *v == "delete";
    }
    if (auto a = n->optional_child("archive_to")) {
      auto v = a->as<std::string>();
      if (!v) return fail(v.error());
      c.retention.archive_to = relative_to(base, *v);
    }
    auto every = n->get_or<double>("apply_every_h", 0.0);
    if (!every) return fail(every.error());
    if (*every < 0) return fail(n->child("apply_every_h")->error(Errc::invalid_argument, "must not be negative"));
    c.retention.apply_every_h = *every;
  }
  if (auto n = doc->optional_child("alerts")) {
    auto a = parse_alerts(*n);
    if (!a) return fail(a.error());
    c.alerts = std::move(*a);
  }
  return c;
}

}  // namespace lithoscan::daemon
