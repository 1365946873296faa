// SPDX-License-Identifier: GPL-3.0-or-later
// A real lithoscand for tests: started as a child process on an ephemeral loopback port with a simulated
// instrument, driven over HTTP with cpp-httplib's client, stopped with SIGTERM or killed with SIGKILL.
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <httplib.h>
// httplib pulls in <resolv.h>, whose `_res` macro breaks Eigen's parameter names in later headers.
#ifdef _res
#undef _res
#endif
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "sim_profile.hpp"
#include "test_support.hpp"

namespace lithoscan::test {

inline std::filesystem::path lithoscand_path() { return LITHOSCAND; }

// A TCP connection to 127.0.0.1:port for clients that speak raw bytes (idle, half-sent, lean readers):
// its descriptor, or -1.
inline int loopback_connect(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return -1;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<const sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

inline std::string slurp_file(const std::filesystem::path& p) { return read_text(p); }

// A profile file for the daemon: the small test phantom, faults, and the profile's runs section.
inline std::filesystem::path write_profile(const std::filesystem::path& dir, const std::string& faults = "",
                                           const std::string& runs = "", int scanner_timeout_ms = 5000, int focus_timeout_ms = 5000) {
  std::string text = sim_profile(faults, 0.0, scanner_timeout_ms, focus_timeout_ms);
  if (!runs.empty()) text += "runs: " + runs + "\n";
  const auto file = dir / "profile.yaml";
  write_text(file, text);
  return file;
}

// A z-stack plan as JSON: `slices` slices of `format` pixels, `channels`, processing steps.
inline nlohmann::json plan_json(int slices, int format = 64, std::vector<std::string> channels = {"fluorescence", "reflection"},
                                std::vector<std::string> processing = {"summary"}, double time_scale = 0.0) {
  return {{"kind", "zstack"},
          {"name", "test"},
          {"settings", {{"objective", "20x"}, {"laser_nm", 488}, {"format", format}, {"scan_hz", 400}, {"channels", channels}}},
          {"zstack", {{"start_um", 0.0}, {"step_um", 1.0}, {"slices", slices}}},
          {"processing", processing},
          {"time_scale", time_scale}};
}

class Daemon {
 public:
  Daemon(std::filesystem::path storage, std::filesystem::path profile, std::vector<std::string> extra = {})
      : storage_(std::move(storage)), profile_(std::move(profile)), extra_(std::move(extra)) {}
  ~Daemon() {
    if (pid_ > 0) kill9();
  }
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  // Starts lithoscand and waits (up to 30 s) for it to serve /healthz.
  bool start(const std::string& listen = "127.0.0.1:0") {
    std::filesystem::create_directories(storage_);
    const auto port_file = storage_ / "port";
    std::filesystem::remove(port_file);
    std::vector<std::string> args{lithoscand_path().string(), "--listen", listen, "--storage", storage_.string(),
                                  "--profile", profile_.string(), "--port-file", port_file.string()};
    args.insert(args.end(), extra_.begin(), extra_.end());
    const auto log = storage_ / "lithoscand.log";
    pid_ = ::fork();
    if (pid_ == 0) {
      std::FILE* f = std::fopen(log.c_str(), "a");
      if (f) {
        ::dup2(::fileno(f), 2);
        ::dup2(::fileno(f), 1);
      }
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      ::execv(argv[0], argv.data());
      ::_exit(127);
    }
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    while (std::chrono::steady_clock::now() < deadline) {
      int status = 0;
      if (::waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        exit_status_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
        return false;
      }
      std::error_code ec;
      if (std::filesystem::file_size(port_file, ec) > 0 && !ec) {
        port_ = std::stoi(slurp_file(port_file));
        auto c = client();
        if (auto r = c.Get("/healthz"); r && r->status == 200) return true;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return false;
  }

  void kill9() {
    if (pid_ <= 0) return;
    ::kill(pid_, SIGKILL);
    int status = 0;
    ::waitpid(pid_, &status, 0);
    pid_ = -1;
  }

  // SIGTERM, then waits (up to 60 s); the exit status (or -1).
  int terminate() {
    if (pid_ <= 0) return exit_status_;
    ::kill(pid_, SIGTERM);
    int status = 0;
    for (int i = 0; i < 6000; ++i) {
      if (::waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        exit_status_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
        return exit_status_;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    kill9();
    return -1;
  }

  // HTTPS: the daemon's configuration has tls; clients then verify nothing (a self-signed certificate).
  void use_tls(bool on = true) { tls_ = on; }

  [[nodiscard]] httplib::Client client(const std::string& token = "") const {
    httplib::Client c(fmt::format("{}://127.0.0.1:{}", tls_ ? "https" : "http", port_));
    c.enable_server_certificate_verification(false);
    c.set_read_timeout(30, 0);
    c.set_connection_timeout(5, 0);
    if (!token.empty()) c.set_bearer_token_auth(token.c_str());
    return c;
  }
  [[nodiscard]] std::string url() const { return "http://127.0.0.1:" + std::to_string(port_); }
  [[nodiscard]] int port() const noexcept { return port_; }
  [[nodiscard]] pid_t pid() const noexcept { return pid_; }
  [[nodiscard]] int exit_status() const noexcept { return exit_status_; }
  [[nodiscard]] std::string log() const { return slurp_file(storage_ / "lithoscand.log"); }
  [[nodiscard]] const std::filesystem::path& storage() const noexcept { return storage_; }

 private:
  std::filesystem::path storage_, profile_;
  std::vector<std::string> extra_;
  pid_t pid_ = -1;
  int port_ = 0;
  bool tls_ = false;
  int exit_status_ = -1;
};

inline nlohmann::json get_json(httplib::Client& c, const std::string& path, int* status = nullptr) {
  auto r = c.Get(path.c_str());
  if (!r) return nullptr;
  if (status) *status = r->status;
  return nlohmann::json::parse(r->body, nullptr, false);
}

inline nlohmann::json post_json(httplib::Client& c, const std::string& path, const std::string& body, int* status = nullptr,
                                const char* type = "application/json") {
  auto r = c.Post(path.c_str(), body, type);
  if (!r) return nullptr;
  if (status) *status = r->status;
  return nlohmann::json::parse(r->body, nullptr, false);
}

// Submits a plan; the run id (empty on failure, with the answer in `answer`).
inline std::string submit(httplib::Client& c, const nlohmann::json& plan, nlohmann::json* answer = nullptr) {
  int status = 0;
  auto j = post_json(c, "/api/v1/runs", plan.dump(), &status);
  if (answer) *answer = j;
  if (status != 201 || !j.is_object()) return {};
  return j.value("id", "");
}

// Polls GET /api/v1/runs/{id} until `done(run)` or the timeout; the last answer.
inline nlohmann::json wait_run(httplib::Client& c, const std::string& id, const std::function<bool(const nlohmann::json&)>& done,
                               std::chrono::seconds timeout = std::chrono::seconds(120)) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  nlohmann::json last;
  while (std::chrono::steady_clock::now() < deadline) {
    last = get_json(c, "/api/v1/runs/" + id);
    if (last.is_object() && done(last)) return last;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return last;
}

inline bool is_final(const nlohmann::json& run) {
  const std::string s = run.value("state", "");
  return s == "done" || s == "failed" || s == "aborted" || s == "interrupted";
}

struct Sse {
  std::uint64_t id = 0;
  std::string event;
  nlohmann::json data;
};

// Reads a run's event stream until it ends (the run is final) or `stop` says so.
inline std::vector<Sse> read_stream(httplib::Client& c, const std::string& id, std::uint64_t last_event_id = 0,
                                    const std::function<bool(const Sse&)>& stop = nullptr) {
  std::vector<Sse> out;
  std::string buffer;
  httplib::Headers headers;
  if (last_event_id > 0) headers.emplace("Last-Event-ID", std::to_string(last_event_id));
  c.Get(("/api/v1/runs/" + id + "/events").c_str(), headers, [&](const char* data, std::size_t n) {
    buffer.append(data, n);
    std::size_t end;
    while ((end = buffer.find("\n\n")) != std::string::npos) {
      std::string block = buffer.substr(0, end);
      buffer.erase(0, end + 2);
      Sse ev;
      std::istringstream lines(block);
      std::string line;
      bool has = false;
      while (std::getline(lines, line)) {
        if (line.rfind("id: ", 0) == 0) ev.id = std::stoull(line.substr(4));
        if (line.rfind("event: ", 0) == 0) ev.event = line.substr(7);
        if (line.rfind("data: ", 0) == 0) {
          ev.data = nlohmann::json::parse(line.substr(6));
          has = true;
        }
      }
      if (!has) continue;
      out.push_back(ev);
      if (stop && stop(ev)) return false;
    }
    return true;
  });
  return out;
}

// A daemon on the simulated profile in a fresh folder (not started).
struct DaemonFixture {
  TempDir dir;
  std::filesystem::path profile = write_profile(dir.path());
  Daemon daemon{dir / "storage", profile};
};

}  // namespace lithoscan::test
