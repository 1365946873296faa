// SPDX-License-Identifier: GPL-3.0-or-later
// Slow, idle and hostile clients (issue 19): a connection over limits.max_connections gets 503 at once,
// idle and half-sent connections do not stall anyone else, event streams are limited per client, and
// bodies that are huge, deeply nested or not UTF-8 get 4xx while the daemon stays healthy. The
// figures (/healthz p99 with hundreds of connections open) are measured in bench/clients, not here.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include "daemon_support.hpp"

namespace lithoscan::test {
namespace {

// A TCP connection to the daemon that sends what it is told and otherwise sits there.
class RawConnection {
 public:
  explicit RawConnection(int port) : fd_(loopback_connect(port)) {}
  ~RawConnection() {
    if (fd_ >= 0) ::close(fd_);
  }
  RawConnection(const RawConnection&) = delete;
  RawConnection& operator=(const RawConnection&) = delete;
  [[nodiscard]] bool connected() const { return fd_ >= 0; }
  bool send(std::string_view s) { return ::send(fd_, s.data(), s.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(s.size()); }

 private:
  int fd_ = -1;
};

class Clients : public ::testing::Test {
 protected:
  void SetUp() override { profile_ = write_profile(dir_.path()); }
  // A daemon whose configuration has these `limits:`.
  std::unique_ptr<Daemon> daemon(const std::string& limits) {
    const auto config = dir_.path() / "lithoscand.yaml";
    write_text(config, "limits: " + limits + "\n");
    auto d = std::make_unique<Daemon>(dir_.path() / "runs", profile_, std::vector<std::string>{"--config", config.string()});
    return d;
  }
  static int healthz(const Daemon& d, double* seconds = nullptr) {
    auto c = d.client();
    c.set_read_timeout(20, 0);
    const auto t0 = std::chrono::steady_clock::now();
    auto r = c.Get("/healthz");
    if (seconds) *seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return r ? r->status : -1;
  }
  TempDir dir_;
  std::filesystem::path profile_;
};

TEST_F(Clients, OverTheConnectionLimitANewConnectionGets503AtOnceAndTheDaemonRecoversWhenTheyClose) {
  auto d = daemon("{threads: 2, max_connections: 8, max_streams: 4, request_timeout_s: 10, keep_alive_s: 10}");
  ASSERT_TRUE(d->start()) << d->log();
  std::vector<std::unique_ptr<RawConnection>> idle;
  for (int i = 0; i < 8; ++i) {
    idle.push_back(std::make_unique<RawConnection>(d->port()));
    ASSERT_TRUE(idle.back()->connected());
  }
  // Once the daemon has accepted all eight (on a loaded machine that can take longer than any fixed
  // sleep: a ninth served meanwhile found a free slot), the next connection is over the limit.
  double took = 0;
  int ninth = -1;
  for (int i = 0; i < 50 && ninth != 503; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    ninth = healthz(*d, &took);
  }
  EXPECT_EQ(ninth, 503) << "the ninth connection is over max_connections: 8";
  // At once: not after an idle connection's keep-alive (10 s) let a thread go.
  EXPECT_LT(took, 5.0);
  auto c = d->client();
  auto metrics = c.Get("/metrics");
  EXPECT_EQ(metrics ? metrics->status : -1, 503);
  idle.clear();
  // The threads see the closed sockets and are free again.
  int status = -1;
  for (int i = 0; i < 100 && status != 200; ++i) {
    status = healthz(*d);
    if (status != 200) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(status, 200);
  auto m = d->client().Get("/metrics");
  ASSERT_TRUE(m);
  EXPECT_NE(m->body.find("lithoscan_limit{name=\"max_connections\"} 8"), std::string::npos) << m->body;
  const std::string key = "\nlithoscan_http_connections_refused_total ";
  const auto refused = m->body.find(key);
  ASSERT_NE(refused, std::string::npos) << m->body;
  EXPECT_GE(std::stoi(m->body.substr(refused + key.size())), 2);
}

TEST_F(Clients, IdleAndHalfSentConnectionsDoNotStallOtherClients) {
  // More idle and half-sent connections than threads kept ready: more threads are started.
  auto d = daemon("{threads: 2, max_connections: 64, request_timeout_s: 10, keep_alive_s: 10}");
  ASSERT_TRUE(d->start()) << d->log();
  std::vector<std::unique_ptr<RawConnection>> held;
  for (int i = 0; i < 20; ++i) {
    held.push_back(std::make_unique<RawConnection>(d->port()));
    ASSERT_TRUE(held.back()->connected());
    if (i % 2 == 1) {
      ASSERT_TRUE(held.back()->send("GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "));
    }
  }
  for (int i = 0; i < 10; ++i) {
    double took = 0;
    EXPECT_EQ(healthz(*d, &took), 200);
    EXPECT_LT(took, 5.0) << "a request waited behind the idle connections";
  }
}

TEST_F(Clients, EventStreamsAreLimitedPerClientAndInAll) {
  auto d = daemon("{threads: 4, max_connections: 32, max_streams: 8, max_streams_per_client: 2}");
  ASSERT_TRUE(d->start()) << d->log();
  // Two live-event streams of this client are open (each on its own connection and thread) ...
  std::atomic<bool> stop{false};
  std::vector<std::thread> readers;
  std::vector<std::unique_ptr<httplib::Client>> streams;
  std::atomic<int> opened{0};
  for (int i = 0; i < 2; ++i) {
    streams.push_back(std::make_unique<httplib::Client>(d->client()));
    readers.emplace_back([&, stream = streams.back().get()] {
      stream->Get("/api/v1/live/events", [&](const char*, std::size_t) {
        opened.fetch_add(1);
        return !stop.load();
      });
    });
  }
  for (int i = 0; i < 200 && opened.load() < 2; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ASSERT_GE(opened.load(), 2);
  // ... so a third gets 503 naming the limit, and everything else still answers.
  auto c = d->client();
  auto r = c.Get("/api/v1/live/events");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 503);
  EXPECT_NE(r->body.find("limit 2 a client"), std::string::npos) << r->body;
  EXPECT_FALSE(r->get_header_value("Retry-After").empty());
  EXPECT_EQ(healthz(*d), 200);
  stop = true;
  for (auto& s : streams) s->stop();  // (closes the streams' sockets)
  for (auto& t : readers) t.join();
}

TEST_F(Clients, HugeDeeplyNestedAndInvalidUtf8BodiesGet4xxAndTheDaemonStaysHealthy) {
  auto d = daemon("{max_body_bytes: 100000}");
  ASSERT_TRUE(d->start()) << d->log();
  auto c = d->client();
  auto status_of = [&](const std::string& body) {
    auto r = c.Post("/api/v1/runs", body, "application/json");
    return r ? r->status : -1;
  };
  EXPECT_EQ(status_of(std::string(200000, ' ')), 413);
  EXPECT_EQ(status_of(std::string(50000, '[') + std::string(50000, ']')), 400);
  EXPECT_EQ(status_of(std::string(30000, '{') ), 400);
  std::string nested_yaml;
  for (int i = 0; i < 5000; ++i) nested_yaml += "[";
  EXPECT_EQ(c.Post("/api/v1/runs", nested_yaml, "application/yaml")->status / 100, 4);
  // A plan whose name is not UTF-8: refused or stored, but the answer is valid JSON and nothing breaks.
  auto r = c.Post("/api/v1/runs", std::string("{\"kind\": \"zstack\", \"name\": \"\xff\xfe\"}"), "application/json");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status / 100, 4) << r->body;
  EXPECT_FALSE(nlohmann::json::parse(r->body, nullptr, false).is_discarded()) << r->body;
  // A URL and a header longer than the server reads (8 KB each): refused, not a crash.
  auto longurl = c.Get(("/api/v1/runs/" + std::string(10000, 'a')).c_str());
  ASSERT_TRUE(longurl);
  EXPECT_EQ(longurl->status / 100, 4);
  httplib::Headers h{{"X-Long", std::string(10000, 'b')}};
  auto longheader = c.Get("/api/v1/runs", h);
  if (longheader) {
    EXPECT_EQ(longheader->status / 100, 4);  // (or the connection is closed)
  }
  EXPECT_EQ(healthz(*d), 200);
}

}  // namespace
}  // namespace lithoscan::test
