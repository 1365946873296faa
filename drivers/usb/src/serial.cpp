// SPDX-License-Identifier: GPL-3.0-or-later
// The serial (termios) transport: raw 8N1 with optional RTS/CTS, poll() for every deadline.
#include <fcntl.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include <fmt/format.h>

#include "lithoscan/drivers/usb/transport.hpp"

namespace lithoscan::drivers::apt {
namespace {

int remaining_ms(Deadline deadline) {
  const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now()).count();
  return static_cast<int>(std::max<long long>(0, left));
}

Result<speed_t> speed_of(int baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 921600: return B921600;
    default: return fail(Errc::invalid_argument, "baud rate {} is not one of 9600 ... 921600", baud);
  }
}

class SerialTransport final : public ByteTransport {
 public:
  SerialTransport(int fd, std::string path) : fd_(fd), path_(std::move(path)) {}
  ~SerialTransport() override { ::close(fd_); }

  Result<void> write(std::span<const std::uint8_t> bytes, Deadline deadline) override {
    std::size_t done = 0;
    while (done < bytes.size()) {
      pollfd p{fd_, POLLOUT, 0};
      const int r = ::poll(&p, 1, remaining_ms(deadline));
      if (r == 0) return fail(Errc::timeout, "{}: the line did not take the message before the deadline", path_);
      if (r < 0 && errno != EINTR) return fail(Errc::io_error, "{}: {}", path_, std::strerror(errno));
      if (p.revents & (POLLHUP | POLLERR)) return fail(Errc::disconnected, "{}: the serial port went away", path_);
      const auto n = ::write(fd_, bytes.data() + done, bytes.size() - done);
      if (n < 0) {
        if (errno == EAGAIN || errno == EINTR) continue;
        return fail(errno == EIO ? Errc::disconnected : Errc::io_error, "{}: write: {}", path_, std::strerror(errno));
      }
      done += static_cast<std::size_t>(n);
    }
    return {};
  }

  Result<std::size_t> read(std::span<std::uint8_t> into, Deadline deadline) override {
    while (true) {
      pollfd p{fd_, POLLIN, 0};
      const int r = ::poll(&p, 1, remaining_ms(deadline));
      if (r == 0) return std::size_t{0};
      if (r < 0) {
        if (errno == EINTR) continue;
        return fail(Errc::io_error, "{}: {}", path_, std::strerror(errno));
      }
      const auto n = ::read(fd_, into.data(), into.size());
      if (n > 0) return static_cast<std::size_t>(n);
      if (n == 0 || errno == EIO || (p.revents & POLLHUP)) {
        return fail(Errc::disconnected, "{}: the serial port went away (the device was unplugged or closed)", path_);
      }
      if (errno != EAGAIN && errno != EINTR) return fail(Errc::io_error, "{}: read: {}", path_, std::strerror(errno));
    }
  }

  void discard_input() override { ::tcflush(fd_, TCIFLUSH); }
  [[nodiscard]] std::string describe() const override { return path_; }

 private:
  int fd_;
  std::string path_;
};

}  // namespace

Result<std::optional<Message>> read_messages(ByteTransport& transport, MessageReader& reader, std::optional<std::uint16_t> wanted,
                                             Deadline deadline, const std::function<void(const Message&)>& other) {
  std::uint8_t buffer[256];
  while (true) {
    while (auto m = reader.next()) {
      if (wanted && m->id == *wanted) return m;
      other(*m);
    }
    if (std::chrono::steady_clock::now() >= deadline) return std::optional<Message>{};
    auto n = transport.read(buffer, deadline);
    if (!n) return fail(n.error());
    reader.feed(std::span<const std::uint8_t>(buffer, *n));
  }
}

Result<std::unique_ptr<ByteTransport>> open_serial(const std::string& path, int baud, bool rtscts) {
  auto speed = speed_of(baud);
  if (!speed) return fail(speed.error().with_context(path));
  const int fd = ::open(path.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) {
    return fail(errno == ENOENT ? Errc::not_found : Errc::io_error, "{}: cannot open the serial port: {}", path, std::strerror(errno));
  }
  termios t{};
  if (::tcgetattr(fd, &t) != 0) {
    const int err = errno;
    ::close(fd);
    return fail(Errc::invalid_argument, "{}: not a serial port: {}", path, std::strerror(err));
  }
  ::cfmakeraw(&t);
  ::cfsetispeed(&t, *speed);
  ::cfsetospeed(&t, *speed);
  t.c_cflag |= CLOCAL | CREAD;
  t.c_cflag &= ~static_cast<tcflag_t>(CSTOPB | PARENB);
  if (rtscts) t.c_cflag |= CRTSCTS;
  t.c_cc[VMIN] = 0;
  t.c_cc[VTIME] = 0;
  ::tcsetattr(fd, TCSANOW, &t);
  int rts = TIOCM_RTS;
  ::ioctl(fd, TIOCMBIS, &rts);  // Thorlabs: set RTS (pseudo-terminals refuse it; no harm)
  ::tcflush(fd, TCIOFLUSH);
  return std::unique_ptr<ByteTransport>(std::make_unique<SerialTransport>(fd, path));
}

}  // namespace lithoscan::drivers::apt
