// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/core/files.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <fstream>
#include <new>
#include <sstream>

namespace lithoscan {
namespace {

Error errno_error(std::string_view what, const std::filesystem::path& file) {
  return Error{Errc::io_error, fmt::format("{}: {} failed: {}", file.string(), what, std::strerror(errno))};
}

}  // namespace

Result<void> sync_directory(const std::filesystem::path& dir) {
  const int fd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return fail(errno_error("open directory", dir));
  const int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) return fail(errno_error("fsync directory", dir));
  return {};
}

AtomicFile::~AtomicFile() {
  if (direct_fd_ >= 0) ::close(direct_fd_);
  if (fd_ >= 0) {
    ::close(fd_);
    std::error_code ec;
    std::filesystem::remove(tmp_, ec);  // not committed: the old file (if any) stays
  }
}

Result<AtomicFile> AtomicFile::create(const std::filesystem::path& file) {
  AtomicFile f;
  f.file_ = file;
  f.tmp_ = file;
  f.tmp_ += ".tmp";
  f.fd_ = ::open(f.tmp_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (f.fd_ < 0) return fail(errno_error("create", f.tmp_));
  return f;
}

AtomicFile::AtomicFile(AtomicFile&& o) noexcept
    : file_(std::move(o.file_)), tmp_(std::move(o.tmp_)), fd_(std::exchange(o.fd_, -1)), direct_fd_(std::exchange(o.direct_fd_, -2)),
      direct_bytes_(o.direct_bytes_), appended_(o.appended_) {}

Result<void> AtomicFile::write(std::string_view bytes) {
  if (fd_ < 0) return fail(Errc::internal, "{}: write after commit", file_.string());
  LITHOSCAN_TRY(pwrite_all(fd_, appended_, bytes));
  appended_ += bytes.size();
  return {};
}

Result<void> AtomicFile::pwrite_all(int fd, std::uint64_t offset, std::string_view bytes) {
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::pwrite(fd, bytes.data() + done, bytes.size() - done, static_cast<off_t>(offset + done));
    if (n < 0) {
      if (errno == EINTR) continue;
      return fail(errno_error("write", tmp_));
    }
    done += static_cast<std::size_t>(n);
  }
  return {};
}

Result<void> AtomicFile::write_at(std::uint64_t offset, std::string_view bytes) {
  if (fd_ < 0) return fail(Errc::internal, "{}: write after commit", file_.string());
  constexpr std::uint64_t a = kDirectAlignment;
  const auto address = reinterpret_cast<std::uintptr_t>(bytes.data());
  const std::uint64_t first = (offset + a - 1) / a * a, last = (offset + bytes.size()) / a * a;  // whole blocks [first, last)
  if (address % a == offset % a && last > first && last - first >= 16 * a) {
    if (direct_fd_ == -2) direct_fd_ = ::open(tmp_.c_str(), O_WRONLY | O_DIRECT | O_CLOEXEC);
    if (direct_fd_ >= 0) {
      const auto at = [&](std::uint64_t o) { return bytes.data() + (o - offset); };
      LITHOSCAN_TRY(pwrite_all(fd_, offset, {bytes.data(), first - offset}));
      std::uint64_t o = first;
      while (o < last) {
        const ssize_t n = ::pwrite(direct_fd_, at(o), last - o, static_cast<off_t>(o));
        if (n < 0 && errno == EINTR) continue;
        if (n <= 0 || static_cast<std::uint64_t>(n) % a != 0) break;  // refused (or short): the rest through the cache
        o += static_cast<std::uint64_t>(n);
        direct_bytes_ += static_cast<std::uint64_t>(n);
      }
      return pwrite_all(fd_, o, {at(o), offset + bytes.size() - o});
    }
  }
  return pwrite_all(fd_, offset, bytes);
}

DirectBuffer::~DirectBuffer() { std::free(memory_); }

char* DirectBuffer::place(std::uint64_t offset, std::size_t size) {
  constexpr std::size_t a = AtomicFile::kDirectAlignment;
  const std::size_t need = size + a;
  if (need > capacity_) {
    std::free(memory_);
    memory_ = static_cast<char*>(std::aligned_alloc(a, (need + a - 1) / a * a));
    if (!memory_) throw std::bad_alloc();
    capacity_ = (need + a - 1) / a * a;
  }
  return memory_ + offset % a;
}

void AtomicFile::start_writeback(std::uint64_t offset, std::uint64_t length) {
  if (fd_ >= 0 && length > 0) (void)::sync_file_range(fd_, static_cast<off_t>(offset), static_cast<off_t>(length), SYNC_FILE_RANGE_WRITE);
}

Result<void> AtomicFile::commit() {
  if (fd_ < 0) return fail(Errc::internal, "{}: committed twice", file_.string());
  if (::fsync(fd_) != 0) return fail(errno_error("fsync", tmp_));
  if (direct_fd_ >= 0) ::close(direct_fd_);
  direct_fd_ = -2;
  ::close(fd_);
  fd_ = -1;
  if (::rename(tmp_.c_str(), file_.c_str()) != 0) {
    auto e = errno_error("rename", file_);
    std::error_code ec;
    std::filesystem::remove(tmp_, ec);
    return fail(e);
  }
  return sync_directory(file_.has_parent_path() ? file_.parent_path() : std::filesystem::path("."));
}

Result<void> write_file_atomic(const std::filesystem::path& file, std::string_view contents) {
  auto f = AtomicFile::create(file);
  if (!f) return fail(f.error());
  LITHOSCAN_TRY(f->write(contents));
  return f->commit();
}

Result<std::string> read_file(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) return fail(Errc::not_found, "{}: cannot open the file", file.string());
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

Result<std::uint64_t> free_disk_bytes(const std::filesystem::path& path) {
  std::filesystem::path p = path.empty() ? std::filesystem::path(".") : path;
  std::error_code ec;
  while (!std::filesystem::exists(p, ec) && p.has_parent_path() && p != p.parent_path()) p = p.parent_path();
  struct statvfs s {};
  if (::statvfs(p.c_str(), &s) != 0) return fail(errno_error("statvfs", p));
  return static_cast<std::uint64_t>(s.f_bavail) * s.f_frsize;
}

std::string utc_timestamp(std::chrono::system_clock::time_point t) {
  const auto secs = std::chrono::time_point_cast<std::chrono::seconds>(t);
  const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(t - secs).count();
  const std::time_t tt = std::chrono::system_clock::to_time_t(secs);
  std::tm tm{};
  ::gmtime_r(&tt, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S", &tm);
  return fmt::format("{}.{:03d}Z", buf, ms);
}

FileLock& FileLock::operator=(FileLock&& other) noexcept {
  if (this != &other) {
    if (fd_ >= 0) ::close(fd_);
    fd_ = std::exchange(other.fd_, -1);
  }
  return *this;
}

FileLock::~FileLock() {
  if (fd_ >= 0) ::close(fd_);  // closing the descriptor releases the flock
}

Result<FileLock> try_lock_file(const std::filesystem::path& file) {
  const int fd = ::open(file.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) return fail(Errc::io_error, "{}: cannot open the lock file: {}", file.string(), std::strerror(errno));
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    ::close(fd);
    if (err == EWOULDBLOCK) return fail(Errc::busy, "{}: locked by another process", file.string());
    return fail(Errc::io_error, "{}: cannot lock: {}", file.string(), std::strerror(err));
  }
  return FileLock(fd);
}

}  // namespace lithoscan
