// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscand's configuration: config/lithoscand.yaml, with command-line flags on top. Relative paths in
// the file are relative to the file's folder; relative paths given as flags, to the working directory.
//
//   profile: sim-confocal.yaml     # instrument profile (omit: the built-in simulated confocal)
//   storage: ../runs               # run folders and the run store (lithoscand.db)
//   listen: 127.0.0.1:8470         # host:port; a non-loopback host needs a token
//   token: ""                      # bearer token for every request but /healthz (or token_file): role admin
//   tokens:                         # named tokens with roles (docs/api.md#tokens-and-roles)
//     - {name: alice, token_file: alice.token, role: operator}   # read | operator | admin
//   limits: {max_body_bytes: 1048576, threads: 16, max_connections: 1024, max_streams: 256,
//            max_streams_per_client: 64, request_timeout_s: 10, keep_alive_s: 5}   # docs/reliability.md
//   engine: {queue_capacity: 8, queue_timeout_ms: 60000, fsync: true}
//   processing: {queue_capacity: 16, queue_timeout_ms: 60000, delay_ms: 0}   # delay_ms: rehearsal only
//   alerts:                         # docs/safety.md#alerts
//     webhooks: [{url: "https://hooks.example/lab", events: [run_failed, queue_held]}]   # events: all if omitted
//     command: /usr/local/bin/page-someone     # optional: argv[1] the event, the JSON on stdin
//     retry: {attempts: 5, backoff_ms: 500, max_backoff_ms: 30000}
//     timeout_ms: 5000                         # per delivery attempt
//     disk_low_gb: 5                           # free space below this raises disk_low
//   tls: {cert: lithoscand.crt, key: lithoscand.key}   # HTTPS with this certificate and key (PEM)
//   retention: {keep_days: 90, keep_gb: 500, unfetched: keep, archive_to: /mnt/archive, apply_every_h: 24}
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "lithoscan/batch/batch.hpp"
#include "lithoscan/core/error.hpp"

namespace lithoscan::daemon {

inline constexpr int kDefaultPort = 8470;

// The events an alert can be raised for.
const std::vector<std::string>& alert_events();  // run_failed, queue_held, disk_low, device_error, watchdog

// What a token may do: read (observe, download), operator (also set properties, submit, control runs,
// live mode, stop-all), admin (also the queue).
enum class AccessRole { read, operator_, admin };
std::string_view access_role_name(AccessRole r) noexcept;

struct ApiToken {
  std::string name;   // in the audit log and the logs (the token itself never is)
  std::string token;
  AccessRole role = AccessRole::admin;
};

struct Webhook {
  std::string url;                  // http:// or https://host[:port][/path]
  std::vector<std::string> events;  // empty: every event
};

// Data lifecycle (docs/safety.md#data-lifecycle).
struct RetentionConfig {
  std::optional<double> keep_days;        // finished runs older than this may go
  std::optional<double> keep_gb;          // while finished runs take more than this, the oldest may go
  bool delete_unfetched = false;          // `unfetched: delete`: also runs nobody downloaded or archived
  std::filesystem::path archive_to;       // POST /api/v1/runs/{id}/archive moves the folder here
  double apply_every_h = 0;               // > 0: the daemon applies the policy this often by itself
  [[nodiscard]] bool active() const { return keep_days.has_value() || keep_gb.has_value(); }
};

struct AlertConfig {
  std::vector<Webhook> webhooks;
  std::string command;
  int attempts = 5;
  std::chrono::milliseconds backoff{500};
  std::chrono::milliseconds max_backoff{30000};
  std::chrono::milliseconds timeout{5000};
  std::uint64_t disk_low_bytes = 5ull << 30;
  std::chrono::milliseconds check_interval{30000};  // of the free space
  std::size_t queue = 256;                          // alerts waiting; beyond, the oldest is dropped
};

// Processing handed to a Slurm cluster.
struct OffloadConfig {
  bool enabled = false;                    // offload: slurm
  batch::SlurmOptions slurm;              // partition, account, time, mem, the Slurm commands
  std::filesystem::path program;           // the lithoscan CLI the task runs (default: beside lithoscand)
  int retries = 1;
  std::chrono::milliseconds poll{5000};    // how often the job's state is looked at
};

struct DaemonConfig {
  std::string profile;                       // file; empty: the built-in simulated confocal
  std::filesystem::path storage = "runs";
  std::string host = "127.0.0.1";
  int port = kDefaultPort;                   // 0: any free port (reported on stdout and in --port-file)
  std::string token;                         // `token:` (or LITHOSCAND_TOKEN): named "token", role admin
  std::vector<ApiToken> tokens;              // `tokens:`
  std::size_t max_body_bytes = 1 << 20;
  // Each open connection (an event stream too) holds one HTTP worker thread for its life: `threads` are
  // kept ready, more are started up to `max_connections`; beyond, a connection gets 503 at once.
  std::size_t threads = 16;
  std::size_t max_connections = 1024;
  std::size_t max_streams = 256;             // concurrent event streams, all clients
  std::size_t max_streams_per_client = 64;   // per remote address
  std::size_t request_timeout_s = 10;        // reading a request, writing a response
  std::size_t keep_alive_s = 5;              // an idle keep-alive connection is closed after this
  std::size_t engine_queue = 8;
  std::chrono::milliseconds engine_queue_timeout{60000};
  bool fsync = true;
  std::size_t engine_max_group = 16;                      // group commit: units stored with one round of fdatasyncs
  std::chrono::milliseconds engine_max_durable_latency{10000};  // acquired -> durable bound (1 ms to 1 h)
  std::size_t processing_queue = 16;
  std::chrono::milliseconds processing_queue_timeout{60000};
  // A pause before each slice or sector reaches the processing steps: rehearses processing that cannot
  // keep up (back-pressure, the loud failure). 0 in production.
  std::chrono::milliseconds processing_delay{0};
  // `processing: {offload: slurm, slurm: {...}}`: a run's processing steps go to Slurm when it has
  // completed, instead of running here (docs/batch.md).
  OffloadConfig offload;
  AlertConfig alerts;
  RetentionConfig retention;
  // HTTPS (`tls: {cert: FILE, key: FILE}`, PEM): the API and the console are then served over TLS only.
  std::filesystem::path tls_cert, tls_key;
};

// Reads the file (errors name file, line and key). Unknown keys are refused.
Result<DaemonConfig> load_daemon_config(const std::filesystem::path& file);

// "127.0.0.1:8470", "[::1]:8470", "localhost:0" -> host, port.
Result<std::pair<std::string, int>> parse_listen(std::string_view text);

// 127.0.0.0/8, ::1 and "localhost".
bool is_loopback(std::string_view host);

// Refuses a non-loopback bind without a token, an empty storage path, nonsense limits.
Result<void> check_config(const DaemonConfig& config);

}  // namespace lithoscan::daemon
