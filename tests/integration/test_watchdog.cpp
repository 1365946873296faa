// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscand under systemd's notify protocol, with a NOTIFY_SOCKET this test owns (an AF_UNIX datagram
// socket in its temporary folder) and WATCHDOG_USEC: READY=1 once it serves, WATCHDOG=1 while it
// answers, no WATCHDOG=1 while its HTTP workers are all held by half-sent requests (the API stalls),
// STOPPING=1 on SIGTERM.
#include <gtest/gtest.h>

#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/un.h>

#include "daemon_support.hpp"

using namespace lithoscan;
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

namespace {

class NotifySocket {
 public:
  explicit NotifySocket(const std::filesystem::path& path) : path_(path) {
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::snprintf(addr.sun_path, sizeof addr.sun_path, "%s", path.c_str());
    ok_ = fd_ >= 0 && ::bind(fd_, reinterpret_cast<const sockaddr*>(&addr), sizeof addr) == 0;
    timeval tv{0, 50000};
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  }
  ~NotifySocket() {
    if (fd_ >= 0) ::close(fd_);
  }
  [[nodiscard]] bool ok() const { return ok_; }
  // Messages received within `window`, each one datagram.
  std::vector<std::string> receive(std::chrono::milliseconds window) {
    std::vector<std::string> out;
    const auto end = Clock::now() + window;
    char buf[4096];
    while (Clock::now() < end) {
      const auto n = ::recv(fd_, buf, sizeof buf, 0);
      if (n > 0) out.emplace_back(buf, static_cast<std::size_t>(n));
    }
    return out;
  }

 private:
  std::filesystem::path path_;
  int fd_ = -1;
  bool ok_ = false;
};

std::size_t count(const std::vector<std::string>& messages, const std::string& what) {
  std::size_t n = 0;
  for (const auto& m : messages) n += m.find(what) != std::string::npos ? 1 : 0;
  return n;
}

// Opens a TCP connection to the daemon and sends half a request: the worker that takes it waits for
// the rest until the read timeout.
int half_request(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<const sockaddr*>(&a), sizeof a) != 0) return -1;
  const char partial[] = "GET /api/v1/devices HTTP/1.1\r\nHost: x\r\n";
  (void)!::send(fd, partial, sizeof partial - 1, MSG_NOSIGNAL);
  return fd;
}

}  // namespace

TEST(Watchdog, NotifiesReadyThenWatchdogWhileItAnswersAndStopsWhenTheApiStalls) {
  test::TempDir dir;
  NotifySocket sock(dir / "notify.sock");
  ASSERT_TRUE(sock.ok());
  const auto profile = test::write_profile(dir.path());
  // Two connections at most: four half-sent requests hold both and the two refusal threads too.
  test::write_text(dir / "lithoscand.yaml", "limits: {threads: 2, max_connections: 2}\n");
  ::setenv("NOTIFY_SOCKET", (dir / "notify.sock").c_str(), 1);
  ::setenv("WATCHDOG_USEC", "400000", 1);  // notify every 200 ms
  test::Daemon d(dir / "storage", profile, {"--config", (dir / "lithoscand.yaml").string()});
  const bool started = d.start();
  ::unsetenv("NOTIFY_SOCKET");
  ::unsetenv("WATCHDOG_USEC");
  ASSERT_TRUE(started) << d.log();

  auto healthy = sock.receive(1200ms);
  EXPECT_EQ(count(healthy, "READY=1"), 1u) << ::testing::PrintToString(healthy);
  EXPECT_GE(count(healthy, "WATCHDOG=1"), 3u) << ::testing::PrintToString(healthy);

  // Both HTTP workers held by half-sent requests: /healthz cannot be answered, so no WATCHDOG=1.
  std::vector<int> held;
  for (int i = 0; i < 4; ++i) held.push_back(half_request(d.port()));
  auto first = sock.receive(500ms);  // (a notification may be on its way still)
  auto stalled = sock.receive(1500ms);
  EXPECT_EQ(count(stalled, "WATCHDOG=1"), 0u) << ::testing::PrintToString(stalled);
  EXPECT_GE(count(first, "STATUS=stalled") + count(stalled, "STATUS=stalled"), 1u) << ::testing::PrintToString(stalled);
  for (int fd : held) ::close(fd);
  auto again = sock.receive(3000ms);  // closed: the workers see the end of the request at once
  EXPECT_GE(count(again, "WATCHDOG=1"), 1u) << "notifying again once it answers\n" << d.log();
  EXPECT_NE(d.log().find("systemd watchdog: not notifying: the API did not answer /healthz"), std::string::npos) << d.log();

  EXPECT_EQ(d.terminate(), 0);
  auto last = sock.receive(300ms);
  EXPECT_EQ(count(last, "STOPPING=1"), 1u) << ::testing::PrintToString(last);
}
